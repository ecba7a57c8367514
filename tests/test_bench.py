"""The NMPC-versus-learned benchmark: a quick run in processes, the same on a local Ray instance."""

import json

import pytest

pytest.importorskip("stable_baselines3")

from formation_apps.bench import BenchArgs, bench, shipped_models  # noqa: E402
from formation_env.families import FAMILIES  # noqa: E402


def args(tmp_path, **kw):
    kw.setdefault("policies", ["nmpc", "feedback", "random"])
    return BenchArgs(scenarios=["paper-triangle"], seeds=2, duration=8.0, settle=4.0, workers=2, out=tmp_path, **kw)


@pytest.mark.slow
def test_quick_bench_in_processes_writes_tables_and_ranks_policies(tmp_path):
    summary = {e["policy"]: e for e in bench(args(tmp_path), progress=False)}
    assert set(summary) == {"nmpc", "feedback", "random"}
    assert summary["nmpc"]["success"] == 1.0 and summary["random"]["success"] == 0.0
    assert summary["nmpc"]["formation_error_rms"] < summary["random"]["formation_error_rms"]
    assert summary["nmpc"]["act_ms"] > summary["feedback"]["act_ms"]
    for name in ("episodes.csv", "summary.csv", "summary.md", "policies.csv", "tradeoff.png", "scenarios.png"):
        assert (tmp_path / name).stat().st_size > 100
    assert "± " in (tmp_path / "summary.md").read_text()
    data = json.loads((tmp_path / "summary.json").read_text())
    assert len(data["summary"]) == 3
    table = {e["policy"]: e for e in data["policies"]}
    assert table["nmpc"]["cost_ratio_median"] == 1.0 and table["random"]["cost_ratio_median"] > 10
    assert table["nmpc"]["act_ms_mean"] == summary["nmpc"]["act_ms"]  # two seeds of equal length


@pytest.mark.slow
def test_same_results_on_a_local_ray_instance(tmp_path):
    pytest.importorskip("ray")
    local = {e["policy"]: e for e in bench(args(tmp_path / "p", policies=["feedback", "random"]), progress=False)}
    on_ray = {
        e["policy"]: e
        for e in bench(args(tmp_path / "r", policies=["feedback", "random"], ray_address="local"), progress=False)
    }
    for name in ("feedback", "random"):
        for m in ("return", "formation_error_rms", "cross_track_error_max", "success"):
            assert on_ray[name][m] == local[name][m]


@pytest.mark.slow
def test_shipped_models_run_in_the_bench(tmp_path):
    models = shipped_models()
    if not models:
        pytest.skip("no shipped models")
    summary = bench(args(tmp_path, policies=models[:1]), progress=False)
    assert summary[0]["episodes"] == 2


def test_unknown_policy_is_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="policies: 'alphago'"):
        bench(args(tmp_path, policies=["alphago"]), progress=False)


def test_quick_suite_bench_runs_every_family_and_writes_a_family_summary(tmp_path):
    from formation_apps.cli import main

    out = tmp_path / "suite"
    assert main(["bench", "--suite", "test", "--quick", "--policies", "feedback", "nmpc", "--out", str(out)]) == 0
    import csv

    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 2 * 6 and {r["family"] for r in rows} == set(FAMILIES)
    families = list(csv.DictReader((out / "families.csv").open()))
    assert {(f["family"], f["policy"]) for f in families} >= {("all", "feedback"), ("all", "nmpc")}
    text = (out / "summary.md").read_text()
    assert text.startswith("Per policy over the scenarios of suite 'test'") and "Suite 'test'" in text
    table = {r["policy"]: r for r in csv.DictReader((out / "policies.csv").open())}
    assert table["nmpc"]["episodes"] == "6" and float(table["nmpc"]["cost_ratio_median"]) == 1.0
    assert float(table["feedback"]["act_ms_mean"]) < float(table["nmpc"]["act_ms_mean"])
    assert (out / "tradeoff.png").stat().st_size > 10_000 and (out / "families.png").stat().st_size > 10_000
    kept = {f["policy"]: float(f["success"]) for f in families if f["family"] == "all"}
    assert kept["feedback"] >= 0.8 and kept["nmpc"] >= 0.8


def test_suite_models_run_on_the_paper_scenarios_and_paper_models_are_skipped_on_the_suite():
    """A suite model (four neighbour slots) reads a paper scenario's two padded; a paper model cannot read four."""
    from formation_apps.bench import BenchArgs, check_policies, run_task
    from formation_env.splits import load_suite

    if not {"dagger-suite", "ppo-paper-triangle"} <= set(shipped_models()):
        pytest.skip("models/dagger-suite or models/ppo-paper-triangle is not shipped")
    args = BenchArgs(scenarios=["paper-triangle"]).resolved()
    assert "dagger-suite" in args.policies and not args.named
    check_policies(args)
    check_policies(BenchArgs(policies=["dagger-suite"], scenarios=["paper-triangle"]).resolved())
    row = run_task("dagger-suite", "paper-triangle", 0, 1.0, 0.5)
    assert row["skipped"] is False and row["steps"] > 0
    assert run_task("ppo-paper-triangle", load_suite("test")[0].to_dict(), 0, 1.0, 0.5)["skipped"] is True
