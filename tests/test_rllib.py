"""RLlib over the parallel env: ``ParallelPettingZooEnv``, and PPO with one shared policy for a few hundred frames.

``ray[rllib]`` pins ``gymnasium==1.2.2``, so these run in the second environment of ``.ci/run``
(``pip install -c constraints/cpu.txt -c constraints/stacks.txt -e ".[stacks]"``) and skip elsewhere.
"""

import math

import numpy as np
import pytest

pytest.importorskip("ray.rllib", reason="ray[rllib] is not installed (it pins gymnasium==1.2.2: see the stacks extra)")

import ray  # noqa: E402
from ray.rllib.algorithms.ppo import PPOConfig  # noqa: E402
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv  # noqa: E402
from ray.tune.registry import register_env  # noqa: E402

import formation_env  # noqa: E402

AGENTS = {"robot_0", "robot_1", "robot_2"}


def test_rllib_parallel_pettingzoo_env():
    env = ParallelPettingZooEnv(formation_env.parallel_env(max_steps=40, render_mode="rgb_array"))
    obs, infos = env.reset(seed=0)
    assert set(obs) == AGENTS and set(env.observation_space.keys()) == AGENTS
    rng = np.random.default_rng(0)
    resets = 0
    for _ in range(100):
        obs, rew, term, trunc, infos = env.step({a: rng.uniform(-1, 1, 4).astype(np.float32) for a in obs})
        assert all(env.observation_space[a].contains(o) for a, o in obs.items())
        assert all(math.isfinite(r) for r in rew.values())
        if term["__all__"] or trunc["__all__"]:
            obs, infos = env.reset()
            resets += 1
    assert resets >= 2  # 40-step episodes, or shorter
    assert env.render().ndim == 3


@pytest.fixture
def local_ray():
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_rllib_ppo_shared_policy_trains_a_few_hundred_frames(local_ray):
    register_env("formation_env_parallel", lambda cfg: ParallelPettingZooEnv(formation_env.parallel_env(**cfg)))
    config = (
        PPOConfig()
        .environment("formation_env_parallel", env_config={"max_steps": 50})
        .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, *args, **kwargs: "shared")
        .env_runners(num_env_runners=0, rollout_fragment_length=100)
        .learners(num_learners=0)
        .training(train_batch_size_per_learner=300, minibatch_size=100, num_epochs=2, lr=3e-4)
        .rl_module(model_config={"fcnet_hiddens": [16, 16]})
        .debugging(seed=0)
    )
    algo = config.build_algo()
    try:
        result = algo.train()
    finally:
        algo.stop()
    runners = result["env_runners"]
    assert runners["num_env_steps_sampled_lifetime"] >= 300
    assert runners["num_episodes_lifetime"] >= 1 and math.isfinite(runners["episode_return_mean"])
    learner = result["learners"]["shared"]
    for key in ("policy_loss", "vf_loss", "entropy", "total_loss"):
        assert math.isfinite(float(learner[key])), key
