"""Smoke runs of every training algorithm with tiny budgets: they train, save, reload and act."""

import json

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO, SAC  # noqa: E402

from baselines.policies import LearnedPolicy  # noqa: E402
from formation_apps.train import TrainArgs, load_config, parse_overrides, train  # noqa: E402
from formation_env import parallel_env  # noqa: E402

TINY = {
    "ppo": {
        "total_timesteps": 1500,
        "n_envs": 1,
        "eval_freq": 600,
        "n_eval_episodes": 1,
        "checkpoint_freq": 600,
        "hyperparams.n_steps": 64,
        "hyperparams.batch_size": 64,
    },
    "sac": {
        "total_timesteps": 1500,
        "n_envs": 1,
        "eval_freq": 600,
        "n_eval_episodes": 1,
        "checkpoint_freq": 600,
        "hyperparams.learning_starts": 200,
    },
    "ppo-central": {
        "total_timesteps": 1500,
        "n_envs": 2,
        "eval_freq": 600,
        "n_eval_episodes": 1,
        "checkpoint_freq": 600,
        "hyperparams.n_steps": 64,
        "hyperparams.batch_size": 64,
    },
    "bc": {"expert_episodes": 1, "epochs": 5},
    "dagger": {"expert_episodes": 1, "rounds": 1, "episodes_per_round": 1, "epochs": 3},
}


def model_obs_shape(run):
    import yaml

    algo = SAC if yaml.safe_load((run / "config.yaml").read_text())["algo"] == "sac" else PPO
    return algo.load(run / "model.zip", device="cpu").observation_space.shape


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(TINY))
def test_train_save_reload_act(algo, tmp_path):
    run = train(TrainArgs(algo=algo, out=tmp_path, overrides=TINY[algo], progress=False, export=tmp_path / "models"))
    exported = tmp_path / "models" / f"{algo}-paper-triangle"
    assert (exported / "model.zip").is_file() and (exported / "config.yaml").is_file()
    if algo in ("ppo", "sac", "ppo-central"):
        assert (exported / "normalization.npz").is_file()  # the configs normalise: plain arrays, no pickle
        assert not list(exported.glob("*.pkl")) and not list(run.glob("*.pkl"))
        with np.load(exported / "normalization.npz", allow_pickle=False) as data:
            assert data["mean"].shape == tuple(data["shape"]) == model_obs_shape(run)
    assert (run / "config.yaml").is_file() and (run / "model.zip").is_file()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["evaluation"]["steps"] >= 1
    if algo in ("ppo", "sac", "ppo-central"):
        assert any((run / "checkpoints").iterdir()) and (run / "eval" / "evaluations.npz").is_file()
        assert any((run / "tb").iterdir())  # TensorBoard logs
    model = (SAC if algo == "sac" else PPO).load(run / "model.zip", device="cpu")
    env = parallel_env()
    obs, _ = env.reset(seed=0)
    actions = LearnedPolicy(model, env.possible_agents, central=algo == "ppo-central").act(obs)
    assert set(actions) == set(env.possible_agents)
    assert all(a.shape == (4,) and np.all(np.abs(a) <= 1.0) for a in actions.values())
    env.step(actions)


def test_config_errors_and_overrides(tmp_path):
    with pytest.raises(ValueError, match="algo"):
        load_config(TrainArgs(algo="a2c"))
    with pytest.raises(ValueError, match="config: no such file"):
        load_config(TrainArgs(algo="ppo", config=tmp_path / "missing.yaml"))
    cfg = load_config(TrainArgs(algo="ppo", overrides=parse_overrides(["hyperparams.n_steps=64", "n_envs=2"])))
    assert cfg["hyperparams"]["n_steps"] == 64 and cfg["n_envs"] == 2
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["n_envs"])


def test_a_linear_schedule_decays_from_its_start_to_zero():
    from formation_apps.train import schedules

    cfg = load_config(TrainArgs(algo="ppo", overrides={"hyperparams.learning_rate": "lin_1e-3"}))
    lr = schedules(cfg["hyperparams"])["learning_rate"]
    assert lr(1.0) == pytest.approx(1e-3) and lr(0.5) == pytest.approx(5e-4) and lr(0.0) == 0.0  # progress remaining
    for bad in ("lin_x", "lin_-1", "lin_inf"):
        with pytest.raises(ValueError, match="hyperparams.learning_rate: expected lin_<a positive number>"):
            load_config(TrainArgs(algo="ppo", overrides={"hyperparams.learning_rate": bad}))


def test_an_imitation_fit_decays_its_learning_rate_to_zero_when_the_config_says_lin(monkeypatch):
    import gymnasium as gym
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    from baselines.imitation import fit

    cfg = load_config(TrainArgs(algo="dagger", overrides={"learning_rate": "lin_2e-3"}))
    assert cfg["learning_rate"] == "lin_2e-3"
    for bad in ("lin_x", "lin_0", "lin_nan", 0.0, -1e-3):
        with pytest.raises(ValueError, match="learning_rate: expected .*lin_<a positive number>"):
            load_config(TrainArgs(algo="bc", overrides={"learning_rate": bad}))
    rates = []

    class Recording(torch.optim.Adam):
        def step(self, closure=None):
            rates.append(self.param_groups[0]["lr"])
            return super().step(closure)

    box = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    policy = ActorCriticPolicy(box, box, lambda _: 1e-3, net_arch=[8])
    obs = np.random.default_rng(0).uniform(-1, 1, (10, 4)).astype(np.float32)
    monkeypatch.setattr(torch.optim, "Adam", Recording)
    fit(policy, obs, obs, epochs=2, batch_size=4, learning_rate="lin_2e-3", seed=0)  # 3 minibatches per epoch
    constant = len(rates)
    fit(policy, obs, obs, epochs=1, batch_size=4, learning_rate=1e-3, seed=0)
    np.testing.assert_allclose(rates[:constant], 2e-3 * (1 - np.arange(6) / 6))
    assert rates[constant:] == [1e-3] * 3


def test_the_activation_is_named_in_the_config_and_reaches_sb3_as_its_torch_module():
    import torch

    from formation_apps.train import schedules

    key = "hyperparams.policy_kwargs.activation_fn"
    shipped = load_config(TrainArgs(algo="ppo", suite="train"))
    assert schedules(shipped["hyperparams"])["policy_kwargs"]["activation_fn"] is torch.nn.ReLU
    cfg = load_config(TrainArgs(algo="ppo", suite="train", overrides=parse_overrides([f"{key}=tanh"])))
    policy = schedules(cfg["hyperparams"])["policy_kwargs"]
    assert policy["activation_fn"] is torch.nn.Tanh and policy["net_arch"] == [64, 64]
    assert cfg["hyperparams"]["policy_kwargs"]["activation_fn"] == "tanh"  # the config keeps the name (config.yaml)
    for bad in ("gelu", ["relu"]):
        with pytest.raises(ValueError, match=rf"--set {key}: expected one of \['relu', 'tanh'\], got"):
            load_config(TrainArgs(algo="ppo", overrides={key: bad}))


TINY_SUITE = {
    "ppo": {**TINY["ppo"], "pool_size": 1, "validation_per_size": 1, "hyperparams.batch_size": 704},
    "dagger": {**TINY["dagger"], "pool_size": 1, "validation_per_size": 1},
}


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(TINY_SUITE))
def test_train_across_the_families(algo, tmp_path):
    """One shared policy trained over every team size, evaluated on validation scenarios, acting for 3 to 8 robots."""
    args = TrainArgs(
        algo=algo, suite="train", out=tmp_path, overrides=TINY_SUITE[algo], progress=False, export=tmp_path / "models"
    )
    run = train(args)
    assert run.name == f"{algo}-suite-s0" and (tmp_path / "models" / f"{algo}-suite" / "model.zip").is_file()
    summary = json.loads((run / "summary.json").read_text())
    evaluation = summary["evaluation"]
    assert set(evaluation) == {"return", "formation_error_rms", "terminated", "success_rate", "episodes"}
    assert evaluation["episodes"] == 6 and evaluation["success_rate"] in {k / 6 for k in range(7)}
    assert summary["wall_time_s"] > 0 and summary["cpu_time_s"] > 0
    from formation_env.splits import load_suite

    for scenario in load_suite("test")[:6]:  # the held-out suite: one policy fits every team size
        env = scenario.make_env()
        policy = LearnedPolicy.load(run, env.possible_agents).for_env(env)
        obs, _ = env.reset(seed=0)
        env.step(policy.act(obs))


def test_suite_errors():
    with pytest.raises(ValueError, match="suite: expected one of .*never sees the test suite"):
        load_config(TrainArgs(algo="ppo", suite="test"))
    with pytest.raises(ValueError, match="suite: .*shared policy"):
        load_config(TrainArgs(algo="ppo-central", suite="train"))
    with pytest.raises(ValueError, match="--set pool_size: expected a positive integer"):
        load_config(TrainArgs(algo="dagger", suite="train", overrides={"pool_size": 0}))
    with pytest.raises(ValueError, match="--set pool_size: expected at most 500000"):
        load_config(TrainArgs(algo="ppo", suite="train", overrides={"pool_size": 500_001}))
    assert load_config(TrainArgs(algo="bc", suite="train"))["pool_size"] >= 1


@pytest.mark.parametrize(
    "override, message",
    [
        ("hyperparams.n_steps=0", r"--set hyperparams.n_steps: expected a positive integer, got 0"),
        ("hyperparams.batch_size=1", r"--set hyperparams.batch_size: expected an integer >= 2"),
        ("hyperparams.gamma=1.5", r"--set hyperparams.gamma: expected a number in \(0, 1\]"),
        ("hyperparams.learning_rate=-1e-3", r"--set hyperparams.learning_rate: expected a positive number"),
        ("n_envs=100000000", r"--set n_envs: expected at most 100000 copies"),
    ],
)
def test_out_of_range_training_settings_are_refused_before_any_work(override, message):
    """These ended in an SB3 AssertionError deep in training, or were accepted (10**8 copies)."""
    with pytest.raises(ValueError, match=message):
        load_config(TrainArgs(algo="ppo", overrides=parse_overrides([override])))


def test_sac_keeps_its_learned_entropy_coefficient():
    cfg = load_config(TrainArgs(algo="sac", overrides=parse_overrides(["hyperparams.ent_coef=auto_0.1"])))
    assert cfg["hyperparams"]["ent_coef"] == "auto_0.1"


@pytest.mark.slow
def test_a_suite_run_records_its_learning_curve_on_the_validation_suite(tmp_path):
    """curve.csv: every validation scenario at the start, every curve_freq slot steps and at the end, clocks rising."""
    import csv

    from baselines.curves import CURVE_FIELDS

    overrides = {**TINY_SUITE["ppo"], "curve_freq": 1400, "total_timesteps": 2800}
    run = train(TrainArgs(algo="ppo", suite="train", out=tmp_path, overrides=overrides, progress=False))
    with (run / "curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == CURVE_FIELDS
    points = sorted({int(r["steps"]) for r in rows})
    assert points[0] == 0 and points[-1] >= 2800 and len(points) >= 3
    assert all(sum(int(r["steps"]) == p for r in rows) == 6 for p in points)  # one validation scenario per size
    wall = [float(r["wall_s"]) for r in rows]
    assert wall == sorted(wall) and wall[0] < 0.5 and wall[-1] > wall[0]
    assert {r["success"] for r in rows} <= {"0.0", "1.0"} and all(float(r["return"]) <= 0 for r in rows)
    with pytest.raises(ValueError, match="--set curve_freq: expected a positive integer"):
        load_config(TrainArgs(algo="ppo", suite="train", overrides={"curve_freq": 0}))


@pytest.mark.slow
def test_dagger_records_a_curve_point_after_every_fit(tmp_path):
    import csv

    overrides = {**TINY_SUITE["dagger"], "curve_freq": 1}
    run = train(TrainArgs(algo="dagger", suite="train", out=tmp_path, overrides=overrides, progress=False))
    with (run / "curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    points = sorted({int(r["steps"]) for r in rows})
    assert len(points) == 2 and 0 < points[0] < points[1]  # labelled robot-steps after BC, then after round 1
    assert len(rows) == 12


def test_a_residual_student_acts_as_the_feedback_law_plus_its_correction(tmp_path):
    """``prior: feedback``: labels are the NMPC's action minus the feedback law's; the policy adds them back."""
    from baselines import imitation
    from baselines.policies import PRIORS
    from controllers import DistributedNMPC, FeedbackPolicy

    assert PRIORS == ("feedback",)
    env = parallel_env()
    tasks = [(env, DistributedNMPC(env))]
    obs, labels = imitation.collect(tasks, 1, seed=3)
    residual_obs, residual = imitation.collect(tasks, 1, seed=3, prior="feedback")
    np.testing.assert_array_equal(obs, residual_obs)  # the expert drives alike: the same states
    feedback = FeedbackPolicy(env)
    first = feedback.act(dict(zip(env.possible_agents, obs[:3])))
    np.testing.assert_allclose(residual[:3], labels[:3] - np.stack(list(first.values())), atol=1e-7)

    model = PPO("MlpPolicy", imitation_env(), seed=0, device="cpu")
    policy = LearnedPolicy(model, env.possible_agents, prior="feedback")
    with pytest.raises(RuntimeError, match="made for an env"):
        policy.act(dict(zip(env.possible_agents, obs[:3])))
    sample = dict(zip(env.possible_agents, obs[:3]))
    plain = LearnedPolicy(model, env.possible_agents).act(sample)
    acted = policy.for_env(env).act(sample)
    for a in env.possible_agents:
        np.testing.assert_allclose(acted[a], np.clip(first[a] + plain[a], -1, 1), atol=1e-6)
    with pytest.raises(ValueError, match="prior: expected one of"):
        LearnedPolicy(model, env.possible_agents, prior="nmpc")
    with pytest.raises(ValueError, match="needs env: shared"):
        LearnedPolicy(model, env.possible_agents, central=True, prior="feedback")


def imitation_env():
    from formation_apps.train import make_vec

    cfg = load_config(TrainArgs(algo="dagger"))
    return make_vec(cfg, TrainArgs(algo="dagger"), 1, 0)


def test_a_prior_is_checked_with_the_config():
    cfg = load_config(TrainArgs(algo="dagger", overrides={"prior": "feedback"}))
    assert cfg["prior"] == "feedback"
    assert load_config(TrainArgs(algo="dagger", suite="train"))["prior"] == "feedback"  # the shipped suite config
    plain = load_config(TrainArgs(algo="dagger", suite="train", overrides=parse_overrides(["prior=null"])))
    assert plain["prior"] is None  # the plain student
    with pytest.raises(ValueError, match="--set prior: expected one of \\('feedback',\\), got 'nmpc'"):
        load_config(TrainArgs(algo="dagger", overrides={"prior": "nmpc"}))
    with pytest.raises(ValueError, match="--set prior: a prior is for the imitation students"):
        load_config(TrainArgs(algo="ppo", overrides={"prior": "feedback"}))


@pytest.mark.slow
def test_a_residual_dagger_run_saves_its_prior_and_reloads_acting_through_it(tmp_path):
    overrides = {**TINY["dagger"], "prior": "feedback"}
    run = train(TrainArgs(algo="dagger", out=tmp_path, overrides=overrides, progress=False))
    env = parallel_env()
    policy = LearnedPolicy.load(run, env.possible_agents)
    assert policy.prior == "feedback"
    from controllers import FeedbackPolicy

    obs, _ = env.reset(seed=0)
    base, acted = FeedbackPolicy(env).act(obs), policy.for_env(env).act(obs)
    correction = LearnedPolicy(policy.model, env.possible_agents).act(obs)
    for a in env.possible_agents:
        np.testing.assert_allclose(acted[a], np.clip(base[a] + correction[a], -1, 1), atol=1e-6)


def test_dagger_keeps_the_fit_that_scored_best_on_the_validation_curve():
    """A round's fit can be worse than the one before: the model ends with the best-scoring round's weights."""
    from baselines import imitation
    from controllers import DistributedNMPC

    class ScriptedCurve:  # the validation scores of rounds 0, 1, 2: round 1 is the best
        scores = [(0.5, -3.0), (0.9, -2.0), (0.9, -2.5)]

        def __init__(self):
            self.weights = []

        def record(self, steps, policy):
            self.weights.append({k: v.clone() for k, v in policy.model.policy.state_dict().items()})

        def last_score(self):
            return self.scores[len(self.weights) - 1]

    env = parallel_env(max_steps=20)
    model = PPO("MlpPolicy", imitation_env(), seed=0, device="cpu")
    cfg = {**load_config(TrainArgs(algo="dagger")), "expert_episodes": 1, "rounds": 2, "episodes_per_round": 1}
    cfg["epochs"] = 2
    curve = ScriptedCurve()
    result = imitation.dagger(model, [(env, DistributedNMPC(env))], cfg, seed=0, log=lambda _: None, curve=curve)
    assert result["kept_round"] == 1 and len(curve.weights) == 3
    final = model.policy.state_dict()
    for key, value in curve.weights[1].items():
        assert final[key].equal(value)
    assert any(not final[k].equal(v) for k, v in curve.weights[2].items())  # the last fit differed
