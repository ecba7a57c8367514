"""The TorchRL env of the batch (:class:`formation_env.torchrl_env.FormationTorchRLEnv`): TorchRL's own spec
check, a collector, trajectories against single parallel envs (across autoresets) and partial resets.

Skipped when TorchRL is absent: ``pip install -e ".[torchrl]"``.
"""

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install -e '.[torchrl]')")

import torch  # noqa: E402
from torchrl.collectors import Collector  # noqa: E402
from torchrl.envs.utils import RandomPolicy, check_env_specs  # noqa: E402

import formation_env  # noqa: E402
from formation_env.torchrl_env import GROUP, FormationTorchRLEnv  # noqa: E402

FLAGS = ("done", "terminated", "truncated")


def test_specs_pass_torchrl_check():
    env = FormationTorchRLEnv(4, max_steps=30)
    check_env_specs(env, seed=0)
    n, obs_dim = 3, env.observation_spec[GROUP, "observation"].shape[-1]
    assert env.batch_size == torch.Size([4])
    assert env.observation_spec[GROUP, "observation"].shape == (4, n, obs_dim)
    action = env.full_action_spec[GROUP, "action"]
    assert action.shape == (4, n, 4) and torch.all(action.space.low == -1) and torch.all(action.space.high == 1)
    assert env.full_reward_spec[GROUP, "reward"].shape == (4, n, 1)
    for key in FLAGS:
        assert env.full_done_spec[key].shape == (4, 1) and env.full_done_spec[GROUP, key].shape == (4, n, 1)
    info = env.observation_spec[GROUP, "info"]
    assert set(info.keys()) == set(formation_env.parallel.INFO_KEYS)
    assert info["formation_error"].shape == (4, n) and info["pose"].shape == (4, n, 3)


def test_unknown_keyword_is_named():
    with pytest.raises(TypeError, match="bogus"):
        FormationTorchRLEnv(2, bogus=1)


def test_package_import_does_not_import_torchrl():
    code = "import sys, formation_env; print('torchrl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_collector_with_a_random_policy():
    env = FormationTorchRLEnv(4, max_steps=30)
    env.set_seed(0)
    collector = Collector(env, RandomPolicy(env.full_action_spec), frames_per_batch=200, total_frames=400)
    frames, ends = 0, 0
    for batch in collector:
        assert batch.batch_size == torch.Size([4, 50])
        assert torch.isfinite(batch["next", GROUP, "reward"]).all()
        assert batch["next", GROUP, "observation"].shape == (
            4,
            50,
            3,
            env.observation_spec[GROUP, "observation"].shape[-1],
        )
        ends += int(batch["next", "done"].sum())
        frames += batch.numel()
    collector.shutdown()
    assert frames == 400 and ends >= 4 * 3  # max_steps 30: every copy ends at least 3 times in 100 steps


def _parallel_trajectory(seed: int, actions: np.ndarray, **kwargs):
    """One parallel env's observations, rewards and ends under ``actions`` ``(T, N, 4)``, reset as TorchRL does."""
    env = formation_env.parallel_env(**kwargs)
    obs, _ = env.reset(seed=seed)
    first, after, rewards, dones = [], [], [], []
    for a in actions:
        first.append(np.stack(list(obs.values())))
        obs, rew, term, trunc, _ = env.step({agent: a[i] for i, agent in enumerate(env.possible_agents)})
        after.append(np.stack(list(obs.values())))
        rewards.append(list(rew.values()))
        dones.append(any(term.values()) or any(trunc.values()))
        if dones[-1]:
            obs, _ = env.reset()  # unseeded: the copy's generator continues
    return np.array(first), np.array(after), np.array(rewards), np.array(dones)


def test_trajectories_equal_single_parallel_envs_across_autoresets():
    b, steps, seed, kwargs = 3, 20, 7, {"max_steps": 8}
    env = FormationTorchRLEnv(b, **kwargs)
    env.set_seed(seed)
    actions = torch.from_numpy(np.random.default_rng(1).uniform(-1, 1, (steps, b, 3, 4)).astype(np.float32))
    td = env.reset()
    first, after, rewards, dones = [], [], [], []
    for t in range(steps):
        first.append(td[GROUP, "observation"].clone())
        td[GROUP, "action"] = actions[t]
        out, td = env.step_and_maybe_reset(td)
        after.append(out["next", GROUP, "observation"])
        rewards.append(out["next", GROUP, "reward"][..., 0])
        dones.append(out["next", "done"][..., 0])
    first, after, rewards, dones = (torch.stack(x).numpy() for x in (first, after, rewards, dones))
    assert dones.any()  # max_steps 8 in 20 steps: the comparison crosses autoresets
    for i in range(b):
        ref = _parallel_trajectory(seed + i, actions[:, i].numpy().astype(np.float64), **kwargs)
        np.testing.assert_array_equal(first[:, i], ref[0])
        np.testing.assert_array_equal(after[:, i], ref[1])
        np.testing.assert_allclose(rewards[:, i], ref[2], rtol=1e-6, atol=1e-6)  # float32 of the float64 rewards
        np.testing.assert_array_equal(dones[:, i], ref[3])


def test_partial_reset_resets_only_the_masked_copies():
    b, seed = 4, 3
    env = FormationTorchRLEnv(b, max_steps=50)
    env.set_seed(seed)
    td = env.reset()
    action = torch.full((b, 3, 4), 0.3)
    for _ in range(5):
        td[GROUP, "action"] = action
        td = env.step(td)["next"]
    before = td.clone()
    mask = torch.tensor([True, False, True, False])
    reset = env.reset(td.clone().set("_reset", mask.unsqueeze(-1)))
    kept = ~mask
    assert torch.equal(reset[GROUP, "observation"][kept], before[GROUP, "observation"][kept])
    assert torch.equal(reset[GROUP, "info", "pose"][kept], before[GROUP, "info", "pose"][kept])
    assert np.array_equal(env.batch.steps, np.where(mask.numpy(), 0, 5))
    for i in np.flatnonzero(mask.numpy()):  # a masked copy starts its second episode, as a single env would
        single = formation_env.parallel_env(max_steps=50)
        single.reset(seed=seed + int(i))
        for _ in range(5):
            single.step(dict.fromkeys(single.possible_agents, np.full(4, 0.3)))
        obs, infos = single.reset()
        np.testing.assert_array_equal(reset[GROUP, "observation"][i].numpy(), np.stack(list(obs.values())))
        assert not torch.equal(reset[GROUP, "observation"][i], before[GROUP, "observation"][i])
    # the group's own reset key works too
    again = env.reset(reset.clone().set((GROUP, "_reset"), kept[:, None, None].expand(b, 3, 1).clone()))
    assert np.array_equal(env.batch.steps, np.zeros(b))
    assert torch.equal(again[GROUP, "observation"][mask], reset[GROUP, "observation"][mask])
