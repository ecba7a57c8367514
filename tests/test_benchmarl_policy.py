"""BenchMARL model folders read without BenchMARL (``baselines.benchmarl_policy``): hand-made actors of known
weights act as computed here, bad folders are one ValueError naming the file and field, the team size picks
the actor (or is refused, named), narrower observations are padded, and the benchmark runs such a folder on a
suite scenario and on the paper triangle. The actors BenchMARL itself trains are checked against its own
policy in tests/test_benchmarl.py (the stacks environment)."""

from pathlib import Path

import numpy as np
import pytest
import yaml

from baselines.benchmarl_policy import (
    TANH_LIMIT,
    BenchmarlPolicy,
    actor_file,
    check_benchmarl_folder,
    is_benchmarl_folder,
    load_actor,
    save_actor,
)
from formation_env import parallel_env
from formation_env.splits import load_suite

OBS = 32  # a family scenario's observation: 9 own entries, 3 preview points, 4 neighbour slots of 5


def known_actor(n: int, distribution: str = "tanh_normal", gain: float = 2.0) -> dict:
    """A two-layer actor: hidden ``h = tanh(obs[:4] + n / 10)``, location ``gain * h``, scale outputs 0.5.

    Its deterministic action is computed by :func:`expected` below, independently of the module.
    """
    w0 = np.zeros((OBS, 4), np.float32)
    w0[np.arange(4), np.arange(4)] = 1.0
    w1 = np.zeros((4, 8), np.float32)
    w1[np.arange(4), np.arange(4)] = gain
    b1 = np.r_[np.zeros(4), np.full(4, 0.5)].astype(np.float32)
    return {
        "weights": [w0, w1],
        "biases": [np.full(4, n / 10, np.float32), b1],
        "activation": "tanh",
        "distribution": distribution,
        "low": -np.ones(4),
        "high": np.ones(4),
        "n_robots": n,
    }


def expected(obs: np.ndarray, n: int, distribution: str = "tanh_normal", gain: float = 2.0) -> np.ndarray:
    loc = gain * np.tanh(obs[..., :4].astype(np.float64) + n / 10)
    return np.clip(np.tanh(loc), -(1 - 1e-6), 1 - 1e-6) if distribution == "tanh_normal" else np.clip(loc, -1, 1)


def make_folder(path: Path, sizes=(3, 4, 5, 6, 7, 8), algo: str = "mappo", **actor_kwargs) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    cfg = {"algo": algo, "env": "shared", "framework": "benchmarl", "team_sizes": list(sizes), "frames": 0, "seed": 0}
    (path / "config.yaml").write_text(yaml.safe_dump(cfg))
    for n in sizes:
        save_actor(path / actor_file(n), **known_actor(n, **actor_kwargs))
    return path


@pytest.fixture
def folder(tmp_path):
    return make_folder(tmp_path / "mappo-suite")


@pytest.mark.parametrize("distribution", ["tanh_normal", "normal"])
def test_known_weights_act_as_computed_by_hand(tmp_path, distribution):
    run = make_folder(tmp_path / "m", distribution=distribution, gain=3.0)
    scenario = [s for s in load_suite("test") if s.n_robots == 5][0]
    env = scenario.make_env()
    obs, _ = env.reset(seed=scenario.seed)
    policy = BenchmarlPolicy.load(run, env.possible_agents).for_env(env)
    policy.reset(0)
    actions = policy.act(obs)
    assert list(actions) == env.possible_agents
    for agent, action in actions.items():
        assert action.dtype == np.float32 and action.shape == (4,)
        np.testing.assert_allclose(action, expected(obs[agent], 5, distribution, 3.0), atol=1e-6)
    # a location far out: the tanh-normal action stays inside the box as TorchRL's SafeTanhTransform keeps it
    steep = make_folder(tmp_path / "steep", distribution=distribution, gain=20.0)
    big = {a: np.full(OBS, 50.0, np.float32) for a in env.possible_agents}
    top = BenchmarlPolicy.load(steep, env.possible_agents).for_env(env).act(big)["robot_0"]
    assert np.all(top == (TANH_LIMIT if distribution == "tanh_normal" else 1.0))
    # only the live robots act
    assert list(policy.act({"robot_1": obs["robot_1"]})) == ["robot_1"]


def test_the_team_size_picks_the_actor_and_a_missing_one_is_refused_naming_it(tmp_path):
    run = make_folder(tmp_path / "m", sizes=(3, 4))
    env3 = parallel_env()  # paper-triangle: 3 robots
    obs, _ = env3.reset(seed=0)
    policy = BenchmarlPolicy.load(run, env3.possible_agents)
    np.testing.assert_allclose(
        policy.for_env(env3).act(obs)["robot_0"],
        expected(np.concatenate([obs["robot_0"], np.zeros(10, np.float32)]), 3),
        atol=1e-6,
    )
    five = [s for s in load_suite("test") if s.n_robots == 5][0].make_env()
    with pytest.raises(ValueError, match=r"no actor for teams of 5 robots \(actor_n5.npz\); it has actors for 3, 4"):
        policy.for_env(five)
    assert not policy.fits(five) and policy.fits(env3)
    with pytest.raises(ValueError, match="teams of 5 robots"):
        policy.for_agents(five.possible_agents).act({a: np.zeros(OBS, np.float32) for a in five.possible_agents})


def test_narrower_observations_are_padded_exactly_as_the_env_with_max_degree_4_gives_them(folder):
    narrow, wide = parallel_env(scenario="paper-triangle"), parallel_env(scenario="paper-triangle", max_degree=4)
    assert narrow.layout.n_slots == 2 and wide.layout.n_slots == 4
    policy = BenchmarlPolicy.load(folder, narrow.possible_agents)
    a, b = policy.for_env(narrow), policy.for_env(wide)
    obs_n, _ = narrow.reset(seed=3)
    obs_w, _ = wide.reset(seed=3)
    for _ in range(5):
        act_n, act_w = a.act(obs_n), b.act(obs_w)
        for agent in narrow.possible_agents:
            np.testing.assert_array_equal(act_n[agent], act_w[agent])
        obs_n, *_ = narrow.step(act_n)
        obs_w, *_ = wide.step(act_w)
    # an actor reading fewer neighbour slots than the env gives is refused, naming max_degree
    small = make_folder(folder.parent / "small", sizes=(3,))
    arrays = known_actor(3)
    arrays["weights"][0] = np.zeros((22, 4), np.float32)  # 2 slots
    save_actor(small / actor_file(3), **arrays)
    with pytest.raises(ValueError, match=r"reads 2 neighbour slots .* the env gives 4 .* max_degree=2"):
        BenchmarlPolicy.load(small, wide.possible_agents).for_env(wide)


def _rewrite(path: Path, **changes) -> None:
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    for key, value in changes.items():
        if value is None:
            del arrays[key]
        else:
            arrays[key] = value
    with path.open("wb") as f:
        np.savez(f, **arrays)


BAD_ACTORS = [
    ({"bias_0": np.zeros(5, np.float32)}, r"bias_0 has shape \(5,\), expected \(4,\)"),
    ({"weight_1": np.zeros((6, 8), np.float32)}, r"weight_1 has shape \(6, 8\), expected \(4, out\)"),
    ({"weight_1": np.zeros((4, 6), np.float32), "bias_1": np.zeros(6, np.float32)}, "gives 6 outputs, expected 8"),
    ({"weight_0": np.zeros(OBS, np.float32)}, r"weight_0 has shape \(32,\), expected \(in, out\)"),
    ({"activation": None}, "missing activation"),
    ({"bias_1": None}, "missing bias_1"),
    ({"weight_7": np.zeros((1, 1), np.float32)}, "unexpected arrays weight_7"),
    ({"activation": np.asarray("gelu")}, "activation: expected one of"),
    ({"distribution": np.asarray("beta")}, "distribution: expected one of"),
    ({"n_robots": np.asarray(4)}, "n_robots: the actor is for teams of 4 robots, the file name says 3"),
    ({"action_low": np.zeros(3, np.float32)}, r"action_low: expected 4 finite floats, got shape \(3,\)"),
    ({"action_high": -np.ones(4, np.float32)}, "action_low must be below action_high"),
    ({"weight_0": np.full((OBS, 4), np.nan, np.float32)}, "weight_0: holds non-finite values"),
    ({"weight_0": np.zeros((OBS, 4), np.int64)}, "weight_0: expected floats"),
    ({"weight_0": np.array([{"code": 1}] * 4, dtype=object)}, "not a readable .npz"),  # never unpickled
]


@pytest.mark.parametrize("changes, message", BAD_ACTORS, ids=[m for _, m in BAD_ACTORS])
def test_a_bad_actor_file_is_one_value_error_naming_the_file_and_field(folder, changes, message):
    from baselines.policies import LearnedPolicy, check_model_folder

    path = folder / actor_file(3)
    _rewrite(path, **changes)
    for load in (lambda: check_model_folder(folder), lambda: LearnedPolicy.load(folder, ["robot_0"])):
        with pytest.raises(ValueError, match=message) as info:
            load()
        assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)


BAD_CONFIGS = [
    ({"framework": "sb3"}, "framework: expected 'benchmarl'"),
    ({"env": "central"}, "env: expected 'shared'"),
    ({"team_sizes": None}, "team_sizes: expected a list of distinct positive integers"),
    ({"team_sizes": [3, 3]}, "team_sizes: expected a list of distinct positive integers"),
    ({"team_sizes": [3, 4, 5, 6, 7]}, "does not list actor_n8.npz"),
]


@pytest.mark.parametrize("changes, message", BAD_CONFIGS, ids=[m for _, m in BAD_CONFIGS])
def test_a_bad_config_is_one_value_error_naming_config_yaml_and_the_field(folder, changes, message):
    from baselines.policies import check_model_folder

    cfg = yaml.safe_load((folder / "config.yaml").read_text())
    (folder / "config.yaml").write_text(yaml.safe_dump({**cfg, **changes}))
    with pytest.raises(ValueError, match=message) as info:
        check_model_folder(folder)
    assert str(info.value).startswith(f"{folder / 'config.yaml'}: ")


def test_a_missing_actor_is_named(folder):
    from baselines.policies import check_model_folder

    (folder / actor_file(6)).unlink()
    with pytest.raises(ValueError, match=f"^{folder / actor_file(6)}: missing$"):
        check_model_folder(folder)
    with pytest.raises(ValueError, match="actor_n3.npz: missing"):
        load_actor(folder / "nowhere" / actor_file(3))


def test_the_shared_loaders_dispatch_on_algo(folder):
    from baselines.policies import LearnedPolicy, check_model_folder
    from formation_apps.bench import is_model_folder, model_folder

    cfg, actors, norm = check_model_folder(folder)
    assert cfg["algo"] == "mappo" and sorted(actors) == [3, 4, 5, 6, 7, 8] and norm is None
    again = check_benchmarl_folder(folder, cfg)
    assert all(np.array_equal(again[n].weights[0], actors[n].weights[0]) for n in actors)
    policy = LearnedPolicy.load(folder, ["robot_0", "robot_1", "robot_2"])
    assert isinstance(policy, BenchmarlPolicy) and policy.observation_size == OBS
    assert is_benchmarl_folder(folder) and is_model_folder(folder) and model_folder(str(folder)) == folder
    assert not is_benchmarl_folder(folder / "actor_n3.npz") and not is_model_folder(folder.parent)
    (folder / "config.yaml").write_text("algo: a2c\nenv: shared\n")
    with pytest.raises(ValueError, match=r"algo: expected one of .*'mappo', 'ippo'"):
        check_model_folder(folder)


@pytest.mark.slow
def test_the_bench_runs_the_folder_on_a_suite_scenario_and_on_the_paper_triangle(folder, tmp_path):
    import csv

    from formation_apps.bench import BenchArgs, check_policies, run_task
    from formation_apps.cli import main

    check_policies(BenchArgs(policies=["nmpc", str(folder)], suite="test").resolved())
    check_policies(BenchArgs(policies=[str(folder)], scenarios=["paper-triangle"]).resolved())
    scenario = load_suite("test")[0]
    row = run_task(str(folder), scenario.to_dict(), scenario.seed, 2.0, 1.0)
    assert row["skipped"] is False and row["steps"] > 0 and row["family"] == scenario.family
    row = run_task(str(folder), "paper-triangle", 0, 2.0, 1.0)
    assert row["skipped"] is False and row["steps"] > 0 and np.isfinite(row["return"])
    out = tmp_path / "bench"
    args = ["bench", "--suite", "test", "--quick", "--policies", str(folder), "--duration", "2", "--workers", "1"]
    assert main([*args, "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "episodes.csv").open()))
    assert len(rows) == 6 and all(r["skipped"] == "False" for r in rows)  # one scenario per family, any team size
    # a folder without the actor of a team size is skipped on that size's scenarios, not an error
    (folder / actor_file(scenario.n_robots)).unlink()
    cfg = yaml.safe_load((folder / "config.yaml").read_text())
    cfg["team_sizes"].remove(scenario.n_robots)
    (folder / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert run_task(str(folder), scenario.to_dict(), scenario.seed, 2.0, 1.0)["skipped"] is True
