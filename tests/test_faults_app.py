"""``formation-env faults``: the sweep's bookkeeping, its files and its command line."""

import json

import pytest

from formation_apps.cli import main
from formation_apps.fault_sweep import FaultArgs, cases, judged, markdown, summarise, targets


def rows():
    out = []
    for seed, base in ((1, 0.010), (2, 0.020)):
        out.append(
            {
                "policy": "nmpc",
                "family": "none",
                "fault": "fault-free",
                "seed": seed,
                "skipped": False,
                "formation_rms": base,
            }
        )
        out.append(
            {
                "policy": "nmpc",
                "family": "loss x delay",
                "fault": "loss 0.5 delay 5",
                "seed": seed,
                "skipped": False,
                "formation_rms": base * (1.5 if seed == 1 else 3.5),
            }
        )
        out.append(
            {
                "policy": "nmpc",
                "family": "loss x delay",
                "fault": "loss 0.3 delay 2",
                "seed": seed,
                "skipped": False,
                "formation_rms": base * 0.5,
            }
        )
    return out


def test_ratios_are_per_seed_against_the_fault_free_run_and_targets_are_judged():
    summary = summarise(rows())
    by = {e["fault"]: e for e in summary}
    assert by["fault-free"]["ratio"] == pytest.approx(1.0)
    assert by["loss 0.5 delay 5"]["ratio"] == pytest.approx(2.5)  # mean of 1.5 and 3.5, not a ratio of means
    assert (by["loss 0.5 delay 5"]["ratio_min"], by["loss 0.5 delay 5"]["ratio_max"]) == pytest.approx((1.5, 3.5))
    goals = {g["case"]: g for g in targets(summary)}
    # the targets judge the RMS itself: 42.5 mm against 15.6, and 7.5 mm against 9.8
    assert not goals["loss 0.5 delay 5"]["met"] and goals["loss 0.3 delay 2"]["met"]
    assert goals["loss 0.3 delay 2"]["ratio"] == pytest.approx(0.5)
    assert not goals["latency jitter 0.5"]["met"]  # not run is not met
    table = markdown(summary, targets(summary), FaultArgs(policies=["nmpc"]).resolved())
    assert "| 50% loss, 5-update delay | 15.6 | 42.5 | 2.50x | NO |" in table and "not run" in table
    # judged only in the configuration the limits are set for
    assert judged(FaultArgs().resolved()) and not judged(FaultArgs(quick=True).resolved())
    assert not judged(FaultArgs(scenario="circle-square").resolved())
    assert all(g["met"] is None for g in targets(summary, judge=False))
    assert "not judged" in markdown(summary, targets(summary, judge=False), FaultArgs(policies=["nmpc"]).resolved())


def test_learned_policies_get_only_the_env_faults():
    args = FaultArgs(policies=["nmpc", "ppo-paper-triangle"]).resolved()
    got = cases(args)
    learned = {c["family"] for c in got if c["policy"] != "nmpc"}
    assert learned == {"none", "env"}
    nmpc = [c for c in got if c["policy"] == "nmpc"]
    grid = [c for c in nmpc if c["family"] == "loss x delay"]
    assert len(grid) == 35 and {c["family"] for c in nmpc} >= {"asynchrony", "bursts", "topology", "env"}


@pytest.mark.slow
def test_the_quick_command_writes_the_table_and_figures(tmp_path, capsys):
    out = tmp_path / "faults"
    assert main(["faults", "--quick", "--policies", "nmpc", "ppo-paper-triangle", "--out", str(out)]) == 0
    for name in ("episodes.csv", "summary.csv", "summary.md", "summary.json", "loss_delay.png", "env_faults.png"):
        assert (out / name).stat().st_size > 0
    data = json.loads((out / "summary.json").read_text())
    assert {g["case"] for g in data["targets"]} == {"loss 0.5 delay 5", "loss 0.3 delay 2", "latency jitter 0.5"}
    assert all(g["met"] is None for g in data["targets"])  # 6 s episodes: not what the limits are set for
    assert "| not judged |" in (out / "summary.md").read_text()
    policies = {e["policy"] for e in data["summary"]}
    assert policies == {"nmpc", "ppo-paper-triangle"}
    assert "only the env faults apply" in capsys.readouterr().out
    assert not list(out.glob(".*tmp")) and not list(out.glob(".*.png"))  # no temporary files left


def test_bad_options_name_the_option(capsys):
    assert main(["faults", "--seeds", "0", "--out", "/tmp/never"]) == 2
    assert "--seeds" in capsys.readouterr().err
    assert main(["faults", "--policies", "nope", "--out", "/tmp/never"]) == 2
    assert "--policies" in capsys.readouterr().err


def test_options_are_checked_before_any_work(tmp_path, capsys, monkeypatch):
    import formation_apps.fault_sweep

    monkeypatch.setattr(formation_apps.fault_sweep, "run_all", lambda *a, **k: pytest.fail("work started"))
    assert main(["faults", "--quick", "--policies", "nmpc", "--out", "/proc/x"]) == 2
    assert "--out" in capsys.readouterr().err
    assert main(["faults", "--policies", "nmpc", "--duration", "5", "--settle", "6", "--out", str(tmp_path / "a")]) == 2
    assert "--settle" in capsys.readouterr().err
    assert main(["faults", "--policies", "no-such-model", "--out", str(tmp_path / "b")]) == 2
    assert "--policies" in capsys.readouterr().err
    short = FaultArgs(quick=True, duration=2.0).resolved()  # --quick sets defaults, explicit options win
    assert (short.seeds, short.duration, short.settle) == (1, 2.0, 1.0)


def test_an_interrupted_sweep_writes_what_finished_marked_partial(tmp_path, monkeypatch):
    import formation_apps.fault_sweep
    import formation_apps.grid

    def two_then_ctrl_c(tasks, workers, done, task):
        for t in tasks[:2]:
            done({"policy": t[0]["policy"], "family": t[0]["family"], "fault": t[0]["label"], "seed": t[1],
                  "skipped": False, "formation_rms": 0.01})  # fmt: skip
        raise KeyboardInterrupt

    monkeypatch.setattr(formation_apps.grid, "run_pool", two_then_ctrl_c)  # the pool of every grid
    out = tmp_path / "faults"
    with pytest.raises(KeyboardInterrupt):
        formation_apps.fault_sweep.run_faults(FaultArgs(policies=["nmpc"], quick=True, out=out), progress=False)
    data = json.loads((out / "summary.json").read_text())
    assert data["partial"] and data["episodes_done"] == 2 and "Ctrl-C" in data["stopped_by"]
    assert (out / "summary.md").read_text().startswith("**Partial**")
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folder left behind
