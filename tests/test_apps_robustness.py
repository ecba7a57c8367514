"""The applications under bad input and interrupts: CLI errors naming the option, model folders checked
whole, normalisation statistics without pickle, output folders written whole, Ctrl-C keeping what finished."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import formation_apps.bench
import formation_apps.experiment
import formation_apps.pool
import formation_apps.train
from formation_apps.cli import main
from formation_apps.records import MARKER, check_output_folder, output_folder
from formation_env import FormationParallelEnv

ROOT = Path(__file__).resolve().parents[1]


def no_work(monkeypatch):
    """Make any real work fail the test: the checks must come first."""

    def forbidden(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    for module, name in [
        (formation_apps.bench, "run_all"),
        (formation_apps.experiment, "_run"),
        (formation_apps.train, "_train"),
        (FormationParallelEnv, "step"),
    ]:
        monkeypatch.setattr(module, name, forbidden)


def siblings(path: Path) -> list[str]:
    """Hidden staging or old copies left beside ``path``."""
    return sorted(p.name for p in path.parent.iterdir() if p.name.startswith(f".{path.name}."))


# --- CLI input errors -------------------------------------------------------------------------------


BAD = [
    (["experiment", "--duration", "inf"], "--duration", "finite"),
    (["experiment", "--duration", "nan"], "--duration", "finite"),
    (["experiment", "--duration", "0"], "--duration", "positive"),
    (["experiment", "--duration", "-1"], "--duration", "positive"),
    (["experiment", "--duration", "abc"], "--duration", "number"),
    (["experiment", "--settle", "-1"], "--settle", ">= 0"),
    (["experiment", "--duration", "5", "--settle", "5"], "--settle", "less than"),
    (["experiment", "--horizon", "0"], "--horizon", "positive integer"),
    (["experiment", "--seed", "-3"], "--seed", ">= 0"),
    (["demo", "--steps", "0"], "--steps", "positive integer"),
    (["demo", "--steps", "50", "--settle", "7"], "--settle", "less than"),
    (["bench", "--seeds", "0"], "--seeds", "positive integer"),
    (["bench", "--workers", "-1"], "--workers", ">= 0"),
    (["bench", "--duration", "inf"], "--duration", "finite"),
    (["bench", "--quick", "--settle", "8"], "--settle", "less than"),
    (["bench", "--policies", "alphago"], "--policies", "alphago"),
    (["experiment", "--out", "/proc/x"], "--out", "cannot be created"),
    (["bench", "--out", "/proc/x/y"], "--out", "cannot be created"),
    (["train", "--algo", "ppo", "--out", "/proc/x"], "--out", "cannot be created"),
    (["train", "--algo", "ppo", "--set", "total_timesteps=abc"], "--set total_timesteps", "an integer"),
    (["train", "--algo", "ppo", "--set", "total_timesteps"], "--set", "KEY=VALUE"),
    (["train", "--algo", "ppo", "--set", "normalize=3"], "--set normalize", "true or false"),
    (["train", "--algo", "ppo", "--set", "hyperparams.n_steps=1.5"], "--set hyperparams.n_steps", "an integer"),
    (
        ["train", "--algo", "ppo", "--set", "hyperparams.learning_rate=fast"],
        "--set hyperparams.learning_rate",
        "finite number",
    ),
    (["train", "--algo", "ppo", "--set", "n_envs=0"], "--set n_envs", "positive integer"),
    (["train", "--algo", "ppo", "--set", "totl_timesteps=5"], "--set totl_timesteps", "not an entry"),
    (["train", "--algo", "ppo", "--set", "hyperparams.n_stepz=5"], "--set hyperparams.n_stepz", "keyword argument"),
    (["train", "--algo", "ppo", "--set", "n_envs.x=5"], "--set n_envs.x", "not a mapping"),
    (["stability", "--r", "nan"], "--r", "finite"),
    (["stability", "--r", "2"], "--r", "less than --rho-max"),
    (["stability", "--lipschitz", "0.5"], "--lipschitz", ">= 1"),
]


@pytest.mark.parametrize("argv, option, expected", BAD, ids=[" ".join(a) for a, _, _ in BAD])
def test_bad_option_is_an_argparse_error_naming_it(argv, option, expected, tmp_path, capsys, monkeypatch):
    no_work(monkeypatch)
    monkeypatch.chdir(tmp_path)  # default output folders land here, if anything were written
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"formation-env {argv[0]}: error: ")
    assert option in last and expected in last, last
    assert not any(tmp_path.iterdir()), "nothing may be written for a rejected command"


def test_corrupt_config_yaml_is_named(tmp_path, capsys, monkeypatch):
    no_work(monkeypatch)
    for text, expected in [
        ("algo: [ppo\n", "not valid YAML"),
        ("- 1\n- 2\n", "mapping"),
        ("algo: ppo\nenv: shared\n", "has no 'n_envs'"),
        (
            (ROOT / "formation_apps/configs/ppo.yaml").read_text().replace("n_envs: 8", "n_envs: many"),
            "n_envs: expected an integer",
        ),
    ]:
        path = tmp_path / "config.yaml"
        path.write_text(text)
        assert main(["train", "--algo", "ppo", "--config", str(path), "--out", str(tmp_path / "runs")]) == 2
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert "--config" in last and str(path) in last and expected in last, last


def test_foreign_output_folder_is_refused_and_untouched(tmp_path, capsys, monkeypatch):
    no_work(monkeypatch)
    mine = tmp_path / "notes"
    mine.mkdir()
    (mine / "thesis.tex").write_text("keep me")
    assert main(["demo", "--out", str(mine)]) == 2
    assert "--out" in capsys.readouterr().err
    assert [p.name for p in mine.iterdir()] == ["thesis.tex"]
    with pytest.raises(ValueError, match="did not write"):
        check_output_folder(tmp_path)  # holds notes/: not an output folder


def test_check_leaves_nothing_behind(tmp_path):
    check_output_folder(tmp_path / "a" / "b" / "c")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="not a folder"):
        (tmp_path / "file").write_text("x")
        check_output_folder(tmp_path / "file" / "out")


# --- output folders written whole ---------------------------------------------------------------------


def old_set(folder: Path) -> dict[str, str]:
    """An output folder as an earlier run wrote it (through ``output_folder``: it carries the marker)."""
    files = {"metrics.json": '{"old": true}', "animation.gif": "GIF89a old", "steps.csv": "old"}
    with output_folder(folder) as staging:
        for name, text in files.items():
            (staging / name).write_text(text)
    return files


def contents(folder: Path) -> dict[str, str]:
    """The files of an output folder but its marker (checked on its own)."""
    return {p.name: p.read_text() for p in folder.iterdir() if p.name != MARKER}


def test_output_folder_replaces_the_whole_set_or_nothing(tmp_path):
    out = tmp_path / "run"
    before = old_set(out)
    with pytest.raises(KeyboardInterrupt):
        with output_folder(out) as staging:
            (staging / "metrics.json").write_text("new")
            raise KeyboardInterrupt
    assert contents(out) == before and siblings(out) == []
    with output_folder(out) as staging:
        (staging / "metrics.json").write_text("new")
        assert contents(out) == before  # nothing replaced until the set is complete
    assert contents(out) == {"metrics.json": "new"}  # the stale GIF and CSV are gone with the old set
    assert json.loads((out / MARKER).read_text())["package"] == "formation_env"  # the new set is marked too
    assert siblings(out) == []
    mask = os.umask(0)
    os.umask(mask)
    assert out.stat().st_mode & 0o777 == 0o777 & ~mask  # not mkdtemp's private 0700


class StepBomb:
    """Replace ``FormationParallelEnv.step``: raise ``exc`` on call number ``at`` (counted over all envs)."""

    def __init__(self, monkeypatch, at: int, exc: type[BaseException] = KeyboardInterrupt):
        self.calls, self.at, self.exc, self.step = 0, at, exc, FormationParallelEnv.step
        monkeypatch.setattr(FormationParallelEnv, "step", lambda env, actions: self(env, actions))

    def __call__(self, env, actions):
        self.calls += 1
        if self.calls == self.at:
            raise self.exc("injected")
        return self.step(env, actions)


@pytest.mark.parametrize("command", ["demo", "experiment"])
def test_interrupted_run_leaves_the_old_folder_as_it_was(command, tmp_path, monkeypatch, capsys):
    out = tmp_path / "run"
    before = old_set(out)
    StepBomb(monkeypatch, at=5)
    argv = ["--steps", "10"] if command == "demo" else ["--duration", "1.2", "--no-animation"]
    assert main([command, *argv, "--out", str(out)]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert contents(out) == before and siblings(out) == []


def test_interrupt_while_writing_the_gif_keeps_the_old_folder(tmp_path, monkeypatch):
    out = tmp_path / "run"
    before = old_set(out)

    def truncated_gif(config, ep, path, *args, **kwargs):
        path.write_bytes(b"GIF89a")  # half written, then Ctrl-C
        raise KeyboardInterrupt

    monkeypatch.setattr(formation_apps.experiment, "animation", truncated_gif)
    with pytest.raises(KeyboardInterrupt):
        formation_apps.experiment.run_experiment(duration=1.2, settle=0.6, out=out, progress=False)
    assert contents(out) == before and siblings(out) == []


def test_interrupted_training_leaves_no_run_folder(tmp_path, monkeypatch):
    def interrupted(args, cfg, run):
        (run / "config.yaml").write_text("partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(formation_apps.train, "_train", interrupted)
    with pytest.raises(KeyboardInterrupt):
        formation_apps.train.train(formation_apps.train.TrainArgs(algo="ppo", out=tmp_path, progress=False))
    assert list(tmp_path.iterdir()) == []


# --- bench: partial results on Ctrl-C ------------------------------------------------------------------


def bench_args(tmp_path, **kw):
    kw = {
        "policies": ["feedback", "random"],
        "scenarios": ["paper-triangle"],
        "seeds": 2,
        "duration": 1.2,
        "settle": 0.6,
        "workers": 1,
        "out": tmp_path / "bench",
        **kw,
    }
    return formation_apps.bench.BenchArgs(**kw)


def test_interrupted_bench_writes_the_finished_episodes_marked_partial(tmp_path, monkeypatch, capsys):
    out = tmp_path / "bench"
    old_set(out)
    StepBomb(monkeypatch, at=25)  # episodes are 10 steps: two finish, the third is interrupted
    with pytest.raises(KeyboardInterrupt):
        formation_apps.bench.bench(bench_args(tmp_path), progress=False)
    data = json.loads((out / "summary.json").read_text())
    assert data["partial"] is True and data["episodes_done"] == 2 and data["episodes_planned"] == 4
    assert "interrupted" in data["stopped_by"]
    assert [e["policy"] for e in data["summary"]] == ["feedback"] and data["summary"][0]["episodes"] == 2
    assert len((out / "episodes.csv").read_text().splitlines()) == 1 + 2
    assert "**Partial**: interrupted (Ctrl-C) after 2 of 4 episodes" in (out / "summary.md").read_text()
    assert "Partial" in capsys.readouterr().out
    assert "animation.gif" not in contents_names(out) and siblings(out) == []  # the stale set went whole


def contents_names(folder: Path) -> list[str]:
    """The file names of an output folder but its marker."""
    return sorted(p.name for p in folder.iterdir() if p.name != MARKER)


def test_bench_interrupted_before_any_episode_writes_an_empty_partial_set(tmp_path, monkeypatch):
    StepBomb(monkeypatch, at=1)
    with pytest.raises(KeyboardInterrupt):
        formation_apps.bench.bench(bench_args(tmp_path), progress=False)
    data = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert data["partial"] is True and data["episodes_done"] == 0 and data["summary"] == []
    assert contents_names(tmp_path / "bench") == [
        "episodes.csv",
        "policies.csv",
        "summary.csv",
        "summary.json",
        "summary.md",
    ]


def test_bench_cli_exits_130_after_writing_partial_results(tmp_path, monkeypatch, capsys):
    StepBomb(monkeypatch, at=15)
    argv = [
        "bench",
        "--policies",
        "feedback",
        "--scenarios",
        "paper-triangle",
        "--seeds",
        "3",
        "--duration",
        "1.2",
        "--workers",
        "1",
        "--out",
        str(tmp_path / "b"),
    ]
    assert main(argv) == 130
    captured = capsys.readouterr()
    assert "formation-env: interrupted" in captured.err and "Partial" in captured.out
    assert json.loads((tmp_path / "b" / "summary.json").read_text())["episodes_done"] == 1


def test_failing_episode_keeps_the_finished_ones_and_raises(tmp_path, monkeypatch):
    StepBomb(monkeypatch, at=15, exc=RuntimeError)
    with pytest.raises(RuntimeError, match="injected"):
        formation_apps.bench.bench(bench_args(tmp_path), progress=False)
    data = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert data["partial"] is True and data["episodes_done"] == 1 and "RuntimeError: injected" in data["stopped_by"]


def test_interrupt_in_the_process_pool_stops_the_workers_at_once(tmp_path, monkeypatch):
    import multiprocessing as mp
    from concurrent.futures import TimeoutError as FuturesTimeout

    parent, step = os.getpid(), FormationParallelEnv.step

    def slow_in_workers(env, actions):  # forked workers inherit it: an episode takes 30 s there
        if os.getpid() != parent:
            time.sleep(3.0)
        return step(env, actions)

    monkeypatch.setattr(FormationParallelEnv, "step", slow_in_workers)
    real, interrupted = formation_apps.pool.as_completed, {}

    def ctrl_c_after_a_second(futures):
        try:
            yield from real(futures, timeout=1.0)
        except FuturesTimeout:
            interrupted["at"] = time.perf_counter()
            raise KeyboardInterrupt from None

    monkeypatch.setattr(formation_apps.pool, "as_completed", ctrl_c_after_a_second)
    with pytest.raises(KeyboardInterrupt):
        formation_apps.bench.bench(bench_args(tmp_path, seeds=4, workers=2), progress=False)
    # a deadline, not a speed: far below the running 30 s episodes (it takes well under a second)
    assert time.perf_counter() - interrupted["at"] < 25.0
    assert mp.active_children() == []  # the workers are gone (joining alone would leave them running)
    data = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert data["partial"] is True and data["episodes_done"] == 0 and data["episodes_planned"] == 8


@pytest.mark.slow
def test_interrupt_on_ray_cancels_the_pending_tasks_and_writes_partial_results(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    real_wait, calls, cancelled = ray.wait, [], []
    real_cancel = ray.cancel

    def wait(pending, **kw):
        calls.append(len(pending))
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_wait(pending, **kw)

    def cancel(ref, **kw):
        cancelled.append(ref)
        return real_cancel(ref, **kw)

    monkeypatch.setattr(ray, "wait", wait)
    monkeypatch.setattr(ray, "cancel", cancel)
    with pytest.raises(KeyboardInterrupt):
        formation_apps.bench.bench(bench_args(tmp_path, seeds=3, ray_address="local"), progress=False)
    data = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert data["partial"] is True and data["episodes_done"] == 2 and data["episodes_planned"] == 6
    assert len(cancelled) == 4


def test_complete_bench_is_not_partial_and_shows_progress(tmp_path, capsys):
    formation_apps.bench.bench(bench_args(tmp_path), progress=True)
    captured = capsys.readouterr()
    assert "bench episodes" in captured.err and "4/4" in captured.err  # tqdm
    assert "| paper-triangle | feedback |" in captured.out and "wrote" in captured.out
    assert "Partial" not in captured.out
    data = json.loads((tmp_path / "bench" / "summary.json").read_text())
    assert data["partial"] is False and data["episodes_done"] == data["episodes_planned"] == 4


@pytest.mark.slow
def test_sigint_stops_the_bench_subprocess_quickly_with_partial_files(tmp_path):
    out = tmp_path / "b"
    cmd = [
        sys.executable,
        "-m",
        "formation_apps.cli",
        "bench",
        "--quick",
        "--policies",
        "nmpc",
        "--seeds",
        "12",
        "--duration",
        "20",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    # SIGINT back to its default in the child: a run started as a background job (as CI may be)
    # inherits it ignored, and Python then installs no KeyboardInterrupt handler
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        cwd=ROOT,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    fd = proc.stderr.fileno()
    os.set_blocking(fd, False)
    err, deadline = b"", time.monotonic() + 120
    while b" 1/12 " not in err and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.05)
        try:
            err += os.read(fd, 1 << 16)
        except BlockingIOError:
            pass
    assert b" 1/12 " in err, err.decode()
    proc.send_signal(signal.SIGINT)
    os.set_blocking(fd, True)
    # the timeout is a deadline only (speed is no test's business on a shared machine); the partial summary
    # with fewer than 12 episodes shows the run stopped rather than finished
    stdout, rest = (b.decode() for b in proc.communicate(timeout=60))
    assert proc.returncode == 130, rest
    data = json.loads((out / "summary.json").read_text())
    assert data["partial"] is True and 1 <= data["episodes_done"] < 12
    assert "Partial" in stdout and "interrupted" in rest


# --- model folders checked whole; statistics without pickle -----------------------------------------------

pytest.importorskip("stable_baselines3")

from baselines.policies import LearnedPolicy, check_model_folder, load_normalization, save_normalization  # noqa: E402

SHIPPED = ROOT / "models" / "ppo-paper-triangle"


@pytest.fixture
def model(tmp_path):
    if not (SHIPPED / "model.zip").is_file():
        pytest.skip("no shipped PPO model")
    folder = tmp_path / "model"
    shutil.copytree(SHIPPED, folder)
    return folder


def corrupt(folder: Path, name: str, data: bytes | None) -> None:
    if data is None:
        (folder / name).unlink()
    else:
        (folder / name).write_bytes(data)


CORRUPT = [
    ("config.yaml", b"algo: [ppo\n", "not valid YAML"),
    ("config.yaml", b"algo: a2c\nenv: shared\n", "algo: expected one of"),
    ("config.yaml", b"algo: ppo\nenv: joint\n", "env: expected one of"),
    ("config.yaml", None, "cannot be read"),
    ("model.zip", b"PK\x03\x04 truncated", "cannot be loaded as an SB3 PPO model"),
    ("model.zip", None, "missing"),
    ("normalization.npz", b"\x93NUMPY garbage", "not a readable .npz"),
    ("normalization.npz", None, "missing, but config.yaml says normalize: true"),
]


@pytest.mark.parametrize("name, data, expected", CORRUPT, ids=[f"{n}-{e}" for n, _, e in CORRUPT])
def test_corrupt_model_folder_is_one_value_error_naming_the_file(model, name, data, expected):
    corrupt(model, name, data)
    with pytest.raises(ValueError) as info:
        LearnedPolicy.load(model, ["robot_0", "robot_1", "robot_2"])
    msg = str(info.value)
    assert str(model / name) in msg and expected in msg and "\n" not in msg


def test_statistics_of_the_wrong_size_or_kind_are_refused(model):
    save_normalization(model / "normalization.npz", np.zeros(5), np.ones(5), 10.0, 1e-8)
    with pytest.raises(ValueError, match="size 5, but model.zip takes 22"):
        check_model_folder(model)
    save_normalization(model / "normalization.npz", np.zeros(22), -np.ones(22), 10.0, 1e-8)
    with pytest.raises(ValueError, match="var >= 0"):
        check_model_folder(model)
    np.savez(
        model / "normalization.npz",
        mean=np.array([{"code": 1}] * 22, dtype=object),
        var=np.ones(22),
        clip_obs=10.0,
        epsilon=1e-8,
        shape=np.array([22]),
    )
    with pytest.raises(ValueError, match="allow_pickle=False"):  # never unpickled
        check_model_folder(model)


def test_a_legacy_pickle_is_not_read(model):
    (model / "normalization.npz").rename(model / "vecnormalize.pkl")
    with pytest.raises(ValueError, match="vecnormalize.pkl, a pickle, is no longer read"):
        check_model_folder(model)


def test_a_model_with_fewer_neighbour_slots_than_the_env_is_refused_naming_max_degree(model):
    from formation_env import parallel_env

    policy = LearnedPolicy.load(model, ["robot_0", "robot_1", "robot_2"])  # trained on paper-triangle: 2 slots
    assert policy.normalizer is not None and policy.fits(parallel_env())
    with pytest.raises(
        ValueError,
        match=r"reads 2 neighbour slots \(observations of size 22\), the env gives 4 "
        r"\(size 32\); make the env with max_degree=2",
    ):
        policy.for_env(parallel_env(max_degree=4))
    with pytest.raises(ValueError, match="takes observations of size 22; the env's robots observe 20 entries"):
        policy.for_env(parallel_env(preview=(0.5,)))  # one preview point fewer: no layout of size 22


def test_bench_checks_model_folders_before_any_episode(model, tmp_path, monkeypatch, capsys):
    no_work(monkeypatch)
    corrupt(model, "normalization.npz", b"garbage")
    with pytest.raises(ValueError, match="normalization.npz: not a readable"):
        formation_apps.bench.bench(bench_args(tmp_path, policies=["feedback", str(model)]), progress=False)
    assert main(["bench", "--policies", str(model), "--out", str(tmp_path / "b")]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("formation-env bench: error: --policies: ") and "normalization.npz" in last
    assert not (tmp_path / "bench").exists() and not (tmp_path / "b").exists()


def test_a_model_fitting_no_scenario_is_refused_up_front(tmp_path, monkeypatch):
    if not (ROOT / "models" / "ppo-central-paper-triangle" / "model.zip").is_file():
        pytest.skip("no shipped central model")
    no_work(monkeypatch)
    with pytest.raises(ValueError, match="fits none of the scenarios circle-square"):
        formation_apps.bench.bench(
            bench_args(tmp_path, policies=["ppo-central-paper-triangle"], scenarios=["circle-square"]), progress=False
        )


def test_saved_statistics_normalise_exactly_as_vecnormalize():
    import gymnasium as gym
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    vn = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]), clip_obs=2.0)
    vn.seed(0)
    vn.reset()
    for _ in range(50):
        vn.step(np.array([vn.action_space.sample()]))
    path = save_normalization(
        Path(os.environ.get("TMPDIR", "/tmp")) / f"norm-{os.getpid()}.npz",
        vn.obs_rms.mean,
        vn.obs_rms.var,
        vn.clip_obs,
        vn.epsilon,
    )
    try:
        norm = load_normalization(path, size=3)
    finally:
        path.unlink()
    x = np.random.default_rng(0).normal(scale=3.0, size=(7, 3)).astype(np.float32)
    np.testing.assert_allclose(norm(x), vn.normalize_obs(x), rtol=1e-6, atol=1e-6)
    assert np.abs(norm(x)).max() <= 2.0


def test_shipped_models_carry_no_pickles_and_load():
    folders = [p for p in (ROOT / "models").iterdir() if (p / "model.zip").is_file()]
    if not folders:
        pytest.skip("no shipped models")
    assert not list((ROOT / "models").glob("*/*.pkl"))
    for folder in folders:
        cfg, model_, norm = check_model_folder(folder)
        assert (norm is not None) == bool(cfg.get("normalize")), folder
