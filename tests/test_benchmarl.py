"""The BenchMARL task class: specs, a MAPPO experiment of a few hundred frames, and QMIX, VDN and IQL on the
discrete actions (``action_type="discrete"``) for a few hundred frames each; the pool task of a family's
team size, and ``formation_apps.benchmarl_suite`` (a tiny MAPPO run on two team sizes) whose exported numpy
actors must act as BenchMARL's own deterministic policy.

BenchMARL pins ``torchrl<0.12``, so these run in the second environment of ``.ci/run``
(``pip install -c constraints/cpu.txt -c constraints/stacks.txt -e ".[stacks]"``) and skip elsewhere.
"""

import math
import pickle
import tempfile

import numpy as np
import pytest

pytest.importorskip("benchmarl", reason="benchmarl is not installed (it pins torchrl<0.12: see the stacks extra)")

import torch  # noqa: E402
from benchmarl.algorithms import IqlConfig, MappoConfig, QmixConfig, VdnConfig  # noqa: E402
from benchmarl.experiment import Experiment, ExperimentConfig  # noqa: E402
from benchmarl.experiment.callback import Callback  # noqa: E402
from benchmarl.models.mlp import MlpConfig  # noqa: E402
from torchrl.data import Categorical  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

import formation_env  # noqa: E402
from baselines.benchmarl_task import GROUP, FormationTask  # noqa: E402


def test_benchmarl_task_class_specs_and_frames():
    task = FormationTask.from_kwargs(max_steps=50)
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    check_env_specs(env, seed=0)
    assert env.batch_size == (2,)  # vectorised: BenchMARL steps the copies as one batch
    assert task.group_map(env) == {GROUP: ["robot_0", "robot_1", "robot_2"]}
    assert task.max_steps(env) == 50 and not task.has_state()
    assert task.supports_continuous_actions() and task.supports_discrete_actions()  # the algorithm chooses
    assert "formation_error" in task.info_spec(env)[GROUP, "info"].keys()
    assert (GROUP, "info") not in task.observation_spec(env).keys(include_nested=True)
    # the specs of one copy, as BenchMARL builds its models from them (the SerialEnv's lead with the copies)
    obs_dim = formation_env.parallel_env(max_steps=50).observation_space("robot_0").shape[0]
    assert task.observation_spec(env)[GROUP, "observation"].shape == (3, obs_dim)
    assert task.action_spec(env)[GROUP, "action"].shape == (3, 4)
    assert task.info_spec(env)[GROUP, "info", "pose"].shape == (3, 3)
    frames = env.rollout(150, break_when_any_done=False)
    assert frames.numel() == 300
    # the copies are seeded seed + k, so they start apart
    assert not torch.equal(frames[0, 0][GROUP, "observation"], frames[1, 0][GROUP, "observation"])
    with pytest.raises(TypeError, match="bogus"):
        FormationTask.from_kwargs(bogus=1)
    continuous = FormationTask.from_kwargs(max_steps=50, action_type="continuous")
    assert not continuous.supports_discrete_actions()
    with pytest.raises(ValueError, match="action_type"):
        continuous.get_env_fun(num_envs=1, continuous_actions=False, seed=0, device="cpu")


def test_the_task_seeds_copy_k_as_a_single_env_seeded_seed_plus_k():
    """The seeding rule of every batched entry point (tests/test_seeding.py), through BenchMARL's env function."""
    import numpy as np

    task = FormationTask.from_kwargs(max_steps=20)
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=11, device="cpu")()
    first = env.reset()[GROUP, "observation"].numpy()
    for k in range(3):
        obs, _ = formation_env.parallel_env(max_steps=20).reset(seed=11 + k)
        np.testing.assert_array_equal(first[k], np.stack(list(obs.values())))


def test_benchmarl_task_discrete_action_spec():
    task = FormationTask.from_kwargs(max_steps=50)
    env = task.get_env_fun(num_envs=2, continuous_actions=False, seed=0, device="cpu")()
    check_env_specs(env, seed=0)
    spec = task.action_spec(env)[GROUP, "action"]
    # one index per robot, as BenchMARL's value-based losses and TorchRL's PettingZooWrapper lay it out
    assert isinstance(spec, Categorical) and spec.shape == (3,) and spec.space.n == 153
    frames = env.rollout(60, break_when_any_done=False)
    assert frames[GROUP, "action"].dtype == torch.int64 and frames[GROUP, "action"].shape == (2, 60, 3)
    assert torch.isfinite(frames["next", GROUP, "reward"]).all()
    discrete = FormationTask.from_kwargs(max_steps=50, action_type="discrete")
    assert discrete.supports_discrete_actions() and not discrete.supports_continuous_actions()


class _Record(Callback):
    """Keeps what the experiment trained on and evaluated."""

    def __init__(self):
        super().__init__()
        self.losses: list[dict[str, float]] = []
        self.optimizer_steps: list[int] = []
        self.episode_rewards: list[torch.Tensor] = []
        self.eval_returns: list[float] = []

    def on_batch_collected(self, batch):
        done = batch["next", GROUP, "done"].squeeze(-1)
        self.episode_rewards.append(batch["next", GROUP, "episode_reward"].squeeze(-1)[done])

    def on_train_end(self, training_td, group):
        assert group == GROUP
        # MAPPO's loss_objective, loss_critic, ...; the value-based losses' one "loss"
        self.losses.append({k: float(training_td[k].mean()) for k in training_td.keys() if k.startswith("loss")})
        self.optimizer_steps.append(training_td.shape[0])

    def on_evaluation_end(self, rollouts):
        self.eval_returns += [float(r["next", GROUP, "reward"].sum()) for r in rollouts]


def _experiment_config(tmp_path):
    """A short, quiet experiment (csv logger only, no checkpoint) writing into ``tmp_path``."""
    config = ExperimentConfig.get_from_yaml()
    config.evaluation_episodes = 2
    config.evaluation_interval = 100
    config.render = False
    config.loggers = ["csv"]
    config.create_json = False
    config.save_folder = str(tmp_path)
    config.checkpoint_at_end = False
    return config


def test_benchmarl_mappo_experiment_a_few_hundred_frames(tmp_path):
    config = _experiment_config(tmp_path)
    config.max_n_frames = 300
    config.on_policy_collected_frames_per_batch = 100
    config.on_policy_n_envs_per_worker = 2  # a batch of two copies, 50 steps each per collected batch
    config.on_policy_n_minibatch_iters = 2
    config.on_policy_minibatch_size = 50
    mlp = MlpConfig(num_cells=[16], layer_class=torch.nn.Linear, activation_class=torch.nn.Tanh)
    record = _Record()
    experiment = Experiment(
        task=FormationTask.from_kwargs(max_steps=50),
        algorithm_config=MappoConfig.get_from_yaml(),
        model_config=mlp,
        critic_model_config=mlp,
        seed=0,
        config=config,
        callbacks=[record],
    )
    experiment.run()

    assert experiment.total_frames == 300 and len(record.losses) == 3
    for losses in record.losses:
        assert {"loss_objective", "loss_critic", "loss_entropy"} <= losses.keys()
        assert all(math.isfinite(v) for v in losses.values()), losses
    # episodes end at 50 steps or earlier, when a robot strays past max_tracking_error: all robots at once
    rewards = torch.cat(record.episode_rewards)
    assert rewards.numel() >= 3 * 2 * 3 and rewards.numel() % 3 == 0 and torch.isfinite(rewards).all()
    assert len(record.eval_returns) >= 2 and all(math.isfinite(r) for r in record.eval_returns)
    assert any(tmp_path.rglob("*.csv"))  # the csv logger wrote its scalars


@pytest.mark.parametrize("algorithm", [QmixConfig, VdnConfig, IqlConfig], ids=["qmix", "vdn", "iql"])
def test_benchmarl_value_based_experiment_on_discrete_actions(tmp_path, algorithm):
    config = _experiment_config(tmp_path)
    config.max_n_frames = 300
    config.off_policy_collected_frames_per_batch = 100
    config.off_policy_n_envs_per_worker = 2  # a batch of two copies, 50 steps each per collected batch
    config.off_policy_n_optimizer_steps = 4
    config.off_policy_train_batch_size = 64
    config.off_policy_memory_size = 1000
    record = _Record()
    experiment = Experiment(
        task=FormationTask.from_kwargs(max_steps=50),
        algorithm_config=algorithm.get_from_yaml(),
        model_config=MlpConfig(num_cells=[16], layer_class=torch.nn.Linear, activation_class=torch.nn.Tanh),
        seed=0,
        config=config,
        callbacks=[record],
    )
    assert not experiment.continuous_actions  # value-based: the task made its envs with action_type="discrete"
    experiment.run()

    assert experiment.total_frames == 300 and len(record.losses) == 3 and record.optimizer_steps == [4, 4, 4]
    for losses in record.losses:
        assert "loss" in losses and all(math.isfinite(v) for v in losses.values()), losses
    rewards = torch.cat(record.episode_rewards)
    assert rewards.numel() >= 3 * 2 * 3 and rewards.numel() % 3 == 0 and torch.isfinite(rewards).all()
    assert len(record.eval_returns) >= 2 and all(math.isfinite(r) for r in record.eval_returns)
    assert any(tmp_path.rglob("*.csv"))


# --- the pool task of one team size, the suite entry point and its numpy actors ------------------------------


def test_pool_task_specs_and_copies_drawing_different_scenarios():
    from formation_env.splits import train_pool

    task = FormationTask.from_pool(5, 12, first_seed=3, max_steps=40)
    env = task.get_env_fun(num_envs=8, continuous_actions=True, seed=0, device="cpu")()
    check_env_specs(env, seed=0)
    assert task.group_map(env) == {GROUP: [f"robot_{i}" for i in range(5)]} and task.max_steps(env) == 40
    # every family scenario has max_degree=4: the same observation layout whatever the team size
    assert task.observation_spec(env)[GROUP, "observation"].shape == (5, 32)
    assert task.action_spec(env)[GROUP, "action"].shape == (5, 4)
    names = [s.name for s in train_pool(5, 12, 3)]
    assert [c.scenario for c in task.pool_configs()] == names
    env.reset()
    first = env.batch.scenario.copy()
    assert len(set(first.tolist())) > 1  # the copies run different scenarios
    env.rollout(100, break_when_any_done=False)  # 40-step episodes: every copy reset twice, drawing again
    assert not np.array_equal(env.batch.scenario, first)
    assert "_pool_cache" not in pickle.loads(pickle.dumps(task)).__dict__  # BenchMARL pickles the task: no path tables
    with pytest.raises(TypeError, match="bogus"):
        FormationTask.from_pool(3, 2, bogus=1)
    with pytest.raises(ValueError, match="first_seed"):
        FormationTask.from_pool(3, 2, first_seed=-1)
    discrete = FormationTask.from_pool(3, 2, action_type="discrete")
    assert discrete.supports_discrete_actions() and not discrete.supports_continuous_actions()
    denv = discrete.get_env_fun(num_envs=2, continuous_actions=False, seed=0, device="cpu")()
    assert isinstance(discrete.action_spec(denv)[GROUP, "action"], Categorical)


TINY = {  # a few hundred frames: two batches of 150 (3 copies x 50 steps), two passes of three minibatches
    "on_policy_collected_frames_per_batch": 150,
    "on_policy_n_envs_per_worker": 3,
    "on_policy_minibatch_size": 50,
    "on_policy_n_minibatch_iters": 2,
    "model.num_cells": [32, 32],
}


def _observations(n_robots: int) -> np.ndarray:
    """Observations ``(K, n, 32)`` of a pool env under random actions, and some far outside them."""
    task = FormationTask.from_pool(n_robots, 4, first_seed=100)
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=7, device="cpu")()
    obs = env.rollout(60, break_when_any_done=False)[GROUP, "observation"].reshape(-1, n_robots, 32).numpy()
    wild = np.random.default_rng(n_robots).normal(scale=30.0, size=(20, n_robots, 32)).astype(np.float32)
    return np.concatenate([obs, wild])


def _benchmarl_actions(policy, obs: np.ndarray) -> np.ndarray:
    """BenchMARL's policy, deterministic as its evaluation runs it (``ExplorationType.DETERMINISTIC``)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    td = TensorDict({GROUP: TensorDict({"observation": torch.from_numpy(obs)}, batch_size=obs.shape[:2])}, [len(obs)])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(td)[GROUP, "action"].numpy()


def _untrained(algo: str, n_robots: int, sets: dict, seed: int = 0) -> Experiment:
    """The experiment of a tiny run as BenchMARL builds it before training (its policy initialised from ``seed``)."""
    from formation_apps.benchmarl_suite import algorithm_config, experiment_config, model_config

    with tempfile.TemporaryDirectory() as tmp:
        experiment = Experiment(
            task=FormationTask.from_pool(n_robots, 4),
            algorithm_config=algorithm_config(algo, sets),
            model_config=model_config(sets),
            critic_model_config=model_config(sets),
            seed=seed,
            config=experiment_config(300, tmp, sets),
        )
        experiment.close()
    return experiment


def test_suite_run_writes_a_model_folder_whose_numpy_actors_act_as_benchmarl(tmp_path):
    import yaml

    from baselines.benchmarl_policy import BenchmarlPolicy, load_actor
    from formation_apps.benchmarl_suite import main, run_suite

    out = tmp_path / "mappo"
    run = run_suite("mappo", 300, 0, out, pool_size=4, sizes=[3, 4], sets=TINY, progress=False)
    names = sorted(p.name for p in out.iterdir())
    assert names == [".formation_env-output", "actor_n3.npz", "actor_n4.npz", "config.yaml", "logs"]
    assert not list(tmp_path.glob(".mappo*"))  # no staging folder left beside it
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert (cfg["algo"], cfg["env"], cfg["framework"], cfg["critic"]) == ("mappo", "shared", "benchmarl", "centralised")
    assert cfg["team_sizes"] == [3, 4] and cfg["frames"] == 300 and cfg["seed"] == 0 and cfg["pool_size"] == 4
    assert cfg["experiment"]["on_policy_minibatch_size"] == 50 and cfg["experiment"]["lr"] == 3e-4
    assert cfg["versions"]["benchmarl"] and cfg["model"]["num_cells"] == [32, 32]
    for n in (3, 4):
        t = cfg["training"][n]
        assert t["frames"] == 300 and t["robot_steps"] == 300 * n and t["wall_time_s"] > 0 and t["cpu_time_s"] > 0
        assert (out / "logs" / f"n{n}" / "train_robot_loss_objective.csv").is_file()
        actor = load_actor(out / f"actor_n{n}.npz", n)
        assert [w.shape for w in actor.weights] == [(32, 32), (32, 32), (32, 8)] and actor.distribution == "tanh_normal"

        # the key check: the numpy actor's deterministic action is BenchMARL's, on the env's observations
        obs = _observations(n)
        theirs = _benchmarl_actions(run.policies[n], obs)
        ours = actor(obs.reshape(-1, 32)).reshape(theirs.shape)
        np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-5)
        assert ours[: len(obs) - 20].std(axis=0).min() > 1e-4  # the actions depend on the observation
        # the trained actor is not its initialisation (the optimiser ran)
        initial = _untrained("mappo", n, TINY).group_policies[GROUP]
        assert np.abs(theirs - _benchmarl_actions(initial, obs)).max() > 1e-4

    # and through the policy over an env's dicts, as the benchmark runs it
    from formation_env.splits import train_pool

    env = train_pool(4, 1, 200)[0].make_env()
    observations, _ = env.reset(seed=0)
    policy = BenchmarlPolicy.load(out, env.possible_agents).for_env(env)
    actions = policy.act(observations)
    stacked = np.stack([observations[a] for a in env.possible_agents])[None]
    np.testing.assert_allclose(
        np.stack([actions[a] for a in env.possible_agents]), _benchmarl_actions(run.policies[4], stacked)[0], atol=1e-5
    )
    assert all(a.dtype == np.float32 and a.shape == (4,) for a in actions.values())

    with pytest.raises(SystemExit):  # a bad option fails before any training, out untouched
        main(["--algo", "mappo", "--frames", "300", "--out", str(out), "--set", "max_n_frames=5"])
    assert (out / "actor_n3.npz").is_file()


def test_saturated_actions_stay_inside_the_box_as_torchrls_safe_tanh_keeps_them(tmp_path):
    """Large locations: TanhNormal's deterministic sample is tanh clamped to +-(1 - 1e-6), not +-1."""
    from baselines.benchmarl_policy import TANH_LIMIT, load_actor, save_actor
    from formation_apps.benchmarl_suite import actor_arrays

    experiment = _untrained("mappo", 3, TINY, seed=2)
    policy = experiment.group_policies[GROUP]
    net = [m for m in policy.modules() if type(m).__name__ == "MultiAgentMLP"][0]
    with torch.no_grad():
        last = [m for m in net.get_stateful_net(copy=False) if isinstance(m, torch.nn.Linear)][-1]
        last.weight.mul_(1e3)  # the policy's own parameters, in place
    actor = load_actor(save_actor(tmp_path / "actor_n3.npz", **actor_arrays(experiment)), 3)
    obs = _observations(3)
    theirs = _benchmarl_actions(policy, obs)
    ours = actor(obs.reshape(-1, 32)).reshape(theirs.shape)
    # locations ~1e3 from sums that cancel: float32 rounding (~1e-7 relative) shows in the few unsaturated actions
    np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-4)
    saturated = np.abs(theirs) == TANH_LIMIT
    assert saturated.mean() > 0.5 and np.array_equal(np.abs(ours) == TANH_LIMIT, saturated)


def test_an_ippo_actor_with_a_normal_distribution_exports_its_location(tmp_path):
    """``use_tanh_normal: false``: the deterministic action is the location itself (untrained weights suffice)."""
    from baselines.benchmarl_policy import load_actor, save_actor
    from formation_apps.benchmarl_suite import actor_arrays

    experiment = _untrained("ippo", 3, {**TINY, "algorithm.use_tanh_normal": False}, seed=1)
    arrays = actor_arrays(experiment)
    assert arrays["distribution"] == "normal" and arrays["n_robots"] == 3
    actor = load_actor(save_actor(tmp_path / "actor_n3.npz", **arrays), 3)
    obs = _observations(3)
    theirs = _benchmarl_actions(experiment.group_policies[GROUP], obs)
    np.testing.assert_allclose(actor(obs.reshape(-1, 32)).reshape(theirs.shape), theirs, rtol=1e-5, atol=1e-5)


def test_suite_options_are_checked_before_any_training(tmp_path):
    from formation_apps.benchmarl_suite import run_suite

    for kwargs, match in [
        ({"algo": "qmix"}, "algo: expected one of"),
        ({"frames": 0}, "frames: expected a positive integer"),
        ({"sizes": [2]}, "sizes: expected distinct team sizes in 3..8"),
        ({"sets": {"bogus": 1}}, "--set bogus: not a field of BenchMARL's ExperimentConfig"),
        ({"sets": {"share_policy_params": False}}, "share_policy_params: set by this module"),
        ({"sets": {"lr": "fast"}}, "lr: expected a float"),
        ({"sets": {"algorithm.bogus": 1}}, "--set algorithm.bogus: not a field of BenchMARL's IppoConfig"),
        ({"sets": {"model.layer_class": "x"}}, "only model.num_cells"),
        ({"sets": {"critic.num_cells": [8]}}, "--set critic.num_cells: expected"),
        ({"pool_size": 0}, "size: expected a positive integer"),
    ]:
        args = {"algo": "ippo", "frames": 300, "seed": 0, "out": tmp_path / "out", **kwargs}
        with pytest.raises(ValueError, match=match):
            run_suite(**args, progress=False)
        assert not (tmp_path / "out").exists()
