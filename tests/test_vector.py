"""The batched vector envs: Gymnasium's ``make_vec`` (vector_entry_point = sync, step by step, across
autoresets), the VecEnv contract of the SB3 slots, and TorchRL over the vector env.

Gymnasium 1.4 ships no checker for vector envs (``gymnasium.utils.env_checker`` takes single envs), so
the contract is checked here: spaces, dtypes, seeds, autoreset and infos against ``SyncVectorEnv``.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import formation_env
from formation_env.batch import FormationBatch
from formation_env.core.faults import FaultConfig
from formation_env.core.paths import Line
from formation_env.parallel import INFO_KEYS
from formation_env.vector import FormationVectorEnv


def rollout(mode, n=6, steps=80, seed=5, action_seed=1, scale=0.6, **kwargs):
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=n, vectorization_mode=mode, **kwargs)
    rng = np.random.default_rng(action_seed)
    out = [envs.reset(seed=seed)]
    for _ in range(steps):
        out.append(envs.step((scale * rng.uniform(-1, 1, envs.action_space.shape)).astype(np.float32)))
    envs.close()
    return out


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert len(x) == len(y)
        for u, v in zip(x, y):
            if isinstance(u, dict):
                assert u.keys() == v.keys(), set(u) ^ set(v)
                for k in u:
                    assert u[k].dtype == v[k].dtype, k
                    np.testing.assert_array_equal(u[k], v[k], err_msg=k)
            else:
                assert np.asarray(u).dtype == np.asarray(v).dtype
                np.testing.assert_array_equal(u, v)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_steps": 20},  # random actions terminate some copies, the time limit truncates others
        {"max_steps": 12, "termination_penalty": 0.0, "max_tracking_error": 0.6},
        {"max_steps": 25, "faults": FaultConfig(pose_noise=0.01, wheel_noise=0.05, neighbour_delay=2, latency=0.5)},
        {"max_steps": 25, "faults": FaultConfig(latency=1.0, latency_jitter=0.5)},
    ],
    ids=["paper", "no-penalty", "faults", "latency-jitter"],
)
def test_vector_entry_point_equals_sync_across_autoresets(kwargs):
    batched, sync = rollout("vector_entry_point", **kwargs), rollout("sync", **kwargs)
    assert_same(batched, sync)
    steps = batched[1:]
    terminated = np.array([s[2] for s in steps])
    truncated = np.array([s[3] for s in steps])
    assert terminated.any() and truncated.any()  # both ends happen, in different copies at different times
    ends = [np.flatnonzero(c) for c in (terminated | truncated).T]
    assert len({tuple(e) for e in ends}) > 1


def test_open_path_truncates_at_its_end():
    kwargs = {"path": Line(2.0), "max_steps": 200, "termination_penalty": 0.0, "max_tracking_error": 5.0}
    batched = rollout("vector_entry_point", n=3, steps=60, scale=0.0, **kwargs)
    assert_same(batched, rollout("sync", n=3, steps=60, scale=0.0, **kwargs))
    assert any(s[3].any() for s in batched[1:])


def test_spaces_metadata_and_registration():
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=4, vectorization_mode="vector_entry_point")
    single = gym.make(formation_env.ENV_ID)
    assert isinstance(envs.unwrapped, FormationVectorEnv) and isinstance(envs, VectorEnv)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert envs.single_observation_space == single.observation_space
    assert envs.single_action_space == single.action_space
    assert envs.observation_space == gym.vector.utils.batch_space(single.observation_space, 4)
    assert envs.action_space.shape == (4, 12)
    obs, infos = envs.reset(seed=0)
    assert obs.dtype == np.float32 and obs in envs.observation_space
    for _ in range(5):
        obs, rew, term, trunc, infos = envs.step(envs.action_space.sample())
        assert obs in envs.observation_space
        assert rew.shape == (4,) and rew.dtype == np.float64 and term.dtype == np.bool_ and trunc.dtype == np.bool_
        assert {k for k in infos if not k.startswith("_")} == set(INFO_KEYS)
        assert infos["formation_error"].shape == (4, 3) and infos["pose"].shape == (4, 3, 3)
        assert infos["_formation_error"].all()
    # the default mode is the batched one
    assert isinstance(gym.make_vec(formation_env.ENV_ID, num_envs=2).unwrapped, FormationVectorEnv)


def test_seeds_per_copy_and_reset_mask():
    envs = FormationVectorEnv(num_envs=3)
    a, _ = envs.reset(seed=10)
    assert not np.array_equal(a[0], a[1])
    b, _ = envs.reset(seed=[10, 11, 12])
    np.testing.assert_array_equal(a, b)
    single = formation_env.FormationGymEnv()
    np.testing.assert_array_equal(single.reset(seed=12)[0], a[2])
    envs.step(np.zeros((3, 12)))
    before = envs.batch.obs.copy()
    obs, infos = envs.reset(options={"reset_mask": np.array([False, True, False])})
    np.testing.assert_array_equal(obs[[0, 2]], before[[0, 2]].reshape(2, -1))
    assert infos["_formation_error"].tolist() == [False, True, False]
    single.reset(seed=11)
    np.testing.assert_array_equal(obs[1], single.reset()[0])  # copy 1 continued its generator (seed 11)
    assert not np.array_equal(obs[1], before[1].reshape(-1))


def test_reset_options_and_bad_arguments():
    envs = FormationVectorEnv(num_envs=2)
    poses = formation_env.FormationGymEnv().parallel.sim.initial_state(np.random.default_rng(0))
    obs, _ = envs.reset(options={"poses": poses["poses"], "s": poses["s"]})
    np.testing.assert_array_equal(obs[0], obs[1])
    with pytest.raises(ValueError, match="num_envs"):
        FormationVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="render_mode"):
        FormationVectorEnv(num_envs=1, render_mode="rgb_array")
    with pytest.raises(TypeError, match="bogus"):
        FormationVectorEnv(num_envs=1, bogus=1)
    with pytest.raises(ValueError, match="shape"):
        envs.step(np.zeros((2, 4)))
    with pytest.raises(ValueError, match="finite"):
        envs.step(np.full((2, 12), np.nan))
    with pytest.raises(ValueError, match="seed"):
        envs.reset(seed=[1, 2, 3])


def test_batch_partial_reset_leaves_other_copies_alone():
    batch = FormationBatch(formation_env.make_config(), 4)
    batch.reset(seeds=[0, 1, 2, 3])
    batch.step(np.full((4, 3, 4), 0.3))
    keep = [batch.obs.copy(), batch.out.reward_terms.copy(), batch.sim.pose.copy(), batch.sim.s_proj.copy()]
    batch.reset([2], [7])
    for before, now in zip(keep, [batch.obs, batch.out.reward_terms, batch.sim.pose, batch.sim.s_proj]):
        np.testing.assert_array_equal(np.delete(before, 2, axis=0), np.delete(now, 2, axis=0))
    single = formation_env.parallel_env()
    obs, _ = single.reset(seed=7)
    np.testing.assert_array_equal(batch.obs[2], np.stack(list(obs.values())))


@pytest.mark.xfail(
    reason="TorchRL 0.15's GymWrapper over this NEXT_STEP vector env builds an empty 'final' spec "
    "and fails its own spec check at construction (CartPole's sync vector env passes)",
    strict=False,
)
def test_torchrl_gym_wrapper_over_make_vec():
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install -e '.[torchrl]')")
    import torch
    from torchrl.collectors import Collector
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    envs = gym.make_vec(formation_env.ENV_ID, num_envs=8, vectorization_mode="vector_entry_point", max_steps=30)
    env = GymWrapper(envs, device="cpu")
    assert env.batch_size == torch.Size([8])
    check_env_specs(env, seed=0)
    policy = None  # random actions from the action spec
    collector = Collector(env, policy, frames_per_batch=80, total_frames=320)
    frames, dones = 0, 0
    for batch in collector:
        assert batch["next", "reward"].shape == (8, 10, 1)
        frames += batch.numel()
        dones += int(batch["next", "done"].sum())
    collector.shutdown()
    assert frames == 320 and dones > 0  # episodes of 30 steps end inside 40 steps per copy


def test_a_closed_vector_env_refuses_later_calls():
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    envs.close()
    with pytest.raises(RuntimeError, match="after close"):
        envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))
    with pytest.raises(RuntimeError, match="after close"):
        envs.reset(seed=1)
