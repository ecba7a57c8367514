"""The parameter-sharing SB3 VecEnv: the VecEnv contract, seeding, episode ends, PPO reproducibility."""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # noqa: E402

from baselines import SharedPolicyVecEnv  # noqa: E402
from formation_env import parallel_env  # noqa: E402


def make(n_envs=2, **kwargs):
    return SharedPolicyVecEnv(lambda: parallel_env(**kwargs), n_envs=n_envs)


def test_shapes_dtypes_and_slots():
    venv = make(n_envs=2)
    assert venv.num_envs == 6
    venv.seed(3)
    obs = venv.reset()
    assert obs.shape == (6, *venv.observation_space.shape) and obs.dtype == np.float32
    obs, rew, done, infos = venv.step(np.zeros((6, 4), dtype=np.float32))
    assert obs.shape == (6, 22) and rew.shape == (6,) and rew.dtype == np.float32
    assert done.dtype == bool and len(infos) == 6
    assert {"reward/state", "formation_error", "pose"} <= set(infos[4])
    assert venv.get_attr("render_mode") == [None] * 6
    assert venv.env_is_wrapped(VecMonitor) == [False] * 6
    venv.set_attr("render_mode", None, indices=[0])
    assert venv.env_method("observation_space", "robot_0", indices=1)[0] == venv.observation_space


def test_copies_get_distinct_seeds_and_the_same_seed_repeats():
    venv = make(n_envs=3)
    venv.seed(0)
    a = venv.reset()
    copies = a.reshape(3, 3, -1)
    assert not np.array_equal(copies[0], copies[1]) and not np.array_equal(copies[1], copies[2])
    venv.seed(0)
    assert np.array_equal(venv.reset(), a)


def test_time_limit_and_terminal_observation():
    venv = make(n_envs=2, max_steps=3)
    venv.seed(1)
    venv.reset()
    for _ in range(3):
        obs, rew, done, infos = venv.step(np.zeros((6, 4), dtype=np.float32))
    assert done.all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (22,)
    assert not np.array_equal(obs[0], infos[0]["terminal_observation"])  # the copy was reset


def test_without_step_infos_a_step_carries_only_the_keys_of_an_episode_end():
    full = make(n_envs=2, max_steps=3)
    lean = SharedPolicyVecEnv(lambda: parallel_env(max_steps=3), n_envs=2, step_infos=False)
    for venv in (full, lean):
        venv.seed(1)
        venv.reset()
    actions = np.random.default_rng(0).uniform(-1, 1, (3, 6, 4)).astype(np.float32)
    for t in range(3):
        a, b = full.step(actions[t]), lean.step(actions[t])
        for x, y in zip(a[:3], b[:3], strict=True):
            assert np.array_equal(x, y)  # the same observations, rewards and dones
        if t < 2:
            assert b[3] == [{}] * 6
    for info_full, info_lean in zip(a[3], b[3], strict=True):
        assert set(info_lean) == {"TimeLimit.truncated", "terminal_observation"}
        assert info_lean["TimeLimit.truncated"] is info_full["TimeLimit.truncated"] is True
        assert np.array_equal(info_lean["terminal_observation"], info_full["terminal_observation"])
    assert set(lean.reset_infos[0]) == set(full.reset_infos[0])  # reset infos keep every key


def test_ppo_learns_the_same_with_and_without_step_infos():
    import torch

    params = []
    for step_infos in (True, False):
        venv = VecMonitor(SharedPolicyVecEnv(lambda: parallel_env(max_steps=20), n_envs=2, step_infos=step_infos))
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=64, n_epochs=2, seed=3, device="cpu").learn(128)
        params.append(torch.nn.utils.parameters_to_vector(model.policy.parameters()).detach())
    assert torch.equal(params[0], params[1])


def test_termination_is_not_a_time_limit():
    venv = make(n_envs=1, max_tracking_error=0.01)
    venv.reset()
    _, _, done, infos = venv.step(np.ones((3, 4), dtype=np.float32))
    assert done.all() and all(info["TimeLimit.truncated"] is False for info in infos)


def test_sb3_wrappers_and_ppo_reproducibility():
    def train(seed):
        venv = VecNormalize(VecMonitor(make(n_envs=2, max_steps=20)))
        model = PPO("MlpPolicy", venv, n_steps=32, batch_size=48, n_epochs=2, seed=seed, device="cpu")
        model.learn(total_timesteps=384)
        return np.concatenate([p.detach().numpy().ravel() for p in model.policy.parameters()])

    a, b = train(7), train(7)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, train(8))


def test_bad_arguments():
    with pytest.raises(ValueError, match="n_envs"):
        make(n_envs=0)
    venv = make(n_envs=1)
    venv.reset()
    with pytest.raises(RuntimeError, match="step_async"):
        venv.step_wait()


def test_baselines_loads_sb3_on_first_use_only():
    # baselines.benchmarl_task is used where stable-baselines3 is absent (the stacks environment)
    code = (
        "import sys, baselines; assert 'stable_baselines3' not in sys.modules; "
        "assert baselines.SharedPolicyVecEnv.__module__ == 'baselines.vec_env'; "
        "assert 'stable_baselines3' in sys.modules; "
        "from baselines import imitation\n"
        "try: baselines.bogus\n"
        "except AttributeError as e: assert 'bogus' in str(e)\n"
        "else: raise SystemExit('no AttributeError')"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
