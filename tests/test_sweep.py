"""``formation-env sweep``: runs over algorithms x seeds, complete run folders or none, in processes and on Ray."""

import csv
import json
import signal
import threading
import time

import pytest

pytest.importorskip("stable_baselines3")

import formation_apps.train  # noqa: E402
from formation_apps.cli import main  # noqa: E402
from formation_apps.sweep import SweepArgs, sweep  # noqa: E402

TINY = {
    "bc:expert_episodes": 1,
    "bc:epochs": 3,
    "ppo:total_timesteps": 256,
    "ppo:n_envs": 1,
    "ppo:eval_freq": 10_000,
    "ppo:checkpoint_freq": 10_000,
    "ppo:n_eval_episodes": 1,
    "ppo:hyperparams.n_steps": 64,
    "ppo:hyperparams.batch_size": 64,
}


def fake_train(fail_seed=None, hang_seed=None):
    """A stand-in for training (inherited by the forked workers): writes a run's files, or part of them."""

    def _train(args, cfg, run):
        (run / "config.yaml").write_text(f"algo: {args.algo}\n")
        if args.seed == fail_seed:
            (run / "model.zip").write_text("half")
            raise RuntimeError("diverged")
        if args.seed == hang_seed:
            (run / "model.zip").write_text("half")
            time.sleep(60)
        (run / "model.zip").write_text("model")
        evaluation = {"return": -0.5 - args.seed, "formation_error_rms": 0.01, "terminated": False}
        result = {"evaluation": evaluation, "wall_time_s": 0.1, "cpu_time_s": 0.1}
        (run / "summary.json").write_text(json.dumps(result))
        return result

    return _train


def leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_a_failed_run_leaves_no_folder_and_the_others_complete(tmp_path, monkeypatch):
    monkeypatch.setattr(formation_apps.train, "_train", fake_train(fail_seed=1))
    rows = sweep(SweepArgs(algos=["bc", "ppo"], seeds=[0, 1, 2], out=tmp_path, workers=2), progress=False)
    status = {r["run"]: r["status"] for r in rows}
    assert status == {
        **{f"{a}-paper-triangle-s{s}": "done" for a in ("bc", "ppo") for s in (0, 2)},
        **{f"{a}-paper-triangle-s1": "failed" for a in ("bc", "ppo")},
    }
    assert not (tmp_path / "bc-paper-triangle-s1").exists() and not (tmp_path / "ppo-paper-triangle-s1").exists()
    assert leftovers(tmp_path) == []
    for name, st in status.items():
        if st == "done":
            assert (tmp_path / name / "model.zip").read_text() == "model"
    failed = [r for r in rows if r["status"] == "failed"]
    assert all("RuntimeError: diverged" in r["error"] for r in failed)
    table = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert [r["run"] for r in table] == [r["run"] for r in rows] and len(table) == 6
    assert float(table[0]["eval_return"]) == -0.5 and "failed" in (tmp_path / "sweep.md").read_text()


def test_an_interrupted_sweep_keeps_complete_runs_only(tmp_path, monkeypatch):
    monkeypatch.setattr(formation_apps.train, "_train", fake_train(hang_seed=1))
    # Python leaves SIGINT ignored when it starts ignored (a background job): Ctrl-C as in a terminal
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    main_thread = threading.main_thread().ident
    timer = threading.Timer(3.0, signal.pthread_kill, (main_thread, signal.SIGINT))  # Ctrl-C while seed 1 trains
    timer.start()
    start = time.perf_counter()
    try:
        with pytest.raises(KeyboardInterrupt):
            sweep(SweepArgs(algos=["bc"], seeds=[0, 1], out=tmp_path, workers=2), progress=False)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, previous)
    assert time.perf_counter() - start < 60  # a deadline: the hanging run (it never ends) was stopped, not waited for
    assert (tmp_path / "bc-paper-triangle-s0" / "summary.json").is_file()
    assert not (tmp_path / "bc-paper-triangle-s1").exists() and leftovers(tmp_path) == []
    record = json.loads((tmp_path / "sweep.json").read_text())
    assert record["partial"] and [r["run"] for r in record["runs"]] == ["bc-paper-triangle-s0"]


def test_resume_keeps_complete_runs_and_trains_the_rest(tmp_path, monkeypatch):
    monkeypatch.setattr(formation_apps.train, "_train", fake_train(fail_seed=1))
    sweep(SweepArgs(algos=["bc"], seeds=[0, 1], out=tmp_path, workers=1), progress=False)
    before = (tmp_path / "bc-paper-triangle-s0" / "model.zip").stat().st_mtime_ns
    monkeypatch.setattr(formation_apps.train, "_train", fake_train())
    rows = sweep(SweepArgs(algos=["bc"], seeds=[0, 1], out=tmp_path, workers=1, resume=True), progress=False)
    assert [r["status"] for r in rows] == ["kept", "done"]
    assert rows[0]["eval_return"] == -0.5 and rows[1]["eval_return"] == -1.5
    assert (tmp_path / "bc-paper-triangle-s0" / "model.zip").stat().st_mtime_ns == before


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--algos", "bc", "--seeds", "0", "0"], "--seeds: each run needs its own folder"),
        (["--algos", "bc", "--set", "ppo:n_envs=2"], "--set ppo:n_envs: 'ppo' is not an algorithm of this sweep"),
        (["--algos", "bc", "ppo", "--set", "epochs=2"], "--set epochs: not an entry of the config"),
        (["--algos", "bc", "--set", "bc:epochs=many"], "--set epochs: expected an integer"),
        (["--algos", "alphago"], "--algos: invalid choice"),
        (["--algos", "bc", "--suites", "test"], "--suites: expected one of ('train',)"),
    ],
)
def test_bad_sweep_options_are_one_line_before_any_work(tmp_path, capsys, argv, message):
    assert main(["sweep", *argv, "--out", str(tmp_path / "sw")]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "sw").exists()


@pytest.mark.slow
def test_tiny_sweep_of_two_algorithms_and_two_seeds_in_processes(tmp_path):
    argv = ["sweep", "--algos", "bc", "ppo", "--seeds", "0", "1", "--out", str(tmp_path), "--no-progress"]
    assert main(argv + [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]) == 0
    rows = list(csv.DictReader((tmp_path / "sweep.csv").open()))
    assert [(r["algo"], r["seed"], r["status"]) for r in rows] == [
        ("bc", "0", "done"),
        ("bc", "1", "done"),
        ("ppo", "0", "done"),
        ("ppo", "1", "done"),
    ]
    for r in rows:
        run = tmp_path / r["run"]
        assert (run / "model.zip").is_file() and float(r["wall_s"]) > 0
        evaluation = json.loads((run / "summary.json").read_text())["evaluation"]
        assert float(r["eval_return"]) == pytest.approx(evaluation["return"])
    assert rows[0]["eval_return"] != rows[1]["eval_return"]  # the seeds differ
    assert leftovers(tmp_path) == []


@pytest.mark.slow
def test_sweep_on_a_local_ray_instance(tmp_path):
    pytest.importorskip("ray")
    overrides = {k: v for k, v in TINY.items() if k.startswith("bc:")}
    rows = sweep(SweepArgs(algos=["bc"], seeds=[0, 1], out=tmp_path, overrides=overrides, ray_address="local"), False)
    assert [r["status"] for r in rows] == ["done", "done"]
    assert all((tmp_path / r["run"] / "summary.json").is_file() for r in rows)
