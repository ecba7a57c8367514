"""The batched vector envs: Gymnasium's ``make_vec`` (vector_entry_point = sync, step by step, across
autoresets, in each autoreset mode), the VecEnv contract of the SB3 slots, TorchRL's Gym route
(``GymWrapper`` over ``make_vec``, ``GymEnv(..., num_envs=N)``) and rendering one copy or all.

Gymnasium 1.4 ships no checker for vector envs (``gymnasium.utils.env_checker`` takes single envs), so
the contract is checked here: spaces, dtypes, seeds, autoreset and infos against ``SyncVectorEnv``.
"""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, VectorEnv

import formation_env
from formation_env.batch import FormationBatch
from formation_env.core.model.injected_faults import FaultConfig
from formation_env.core.model.reference_paths import Line
from formation_env.parallel import INFO_KEYS
from formation_env.vector import FormationVectorEnv


def rollout(mode, n=6, steps=80, seed=5, action_seed=1, scale=0.6, autoreset_mode=AutoresetMode.NEXT_STEP, **kwargs):
    """Every reset and step output of ``steps`` random steps of ``make_vec(..., vectorization_mode=mode)``.

    ``"sync"`` is Gymnasium's ``SyncVectorEnv`` over the Gymnasium view, in ``autoreset_mode`` as ours.
    With ``DISABLED`` the copies that ended are reset after each step (``reset_mask``), as a user must.
    """
    if mode == "sync":
        kwargs["vector_kwargs"] = {"autoreset_mode": autoreset_mode}
    else:
        kwargs["autoreset_mode"] = autoreset_mode
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=n, vectorization_mode=mode, **kwargs)
    assert envs.metadata["autoreset_mode"] == AutoresetMode(autoreset_mode)
    rng = np.random.default_rng(action_seed)
    out = [envs.reset(seed=seed)]
    for _ in range(steps):
        out.append(envs.step((scale * rng.uniform(-1, 1, envs.action_space.shape)).astype(np.float32)))
        ended = out[-1][2] | out[-1][3]
        if AutoresetMode(autoreset_mode) == AutoresetMode.DISABLED and ended.any():
            out.append(envs.reset(options={"reset_mask": ended}))
    envs.close()
    return out


def assert_same_infos(u, v, where=""):
    """Equal vector infos: the same keys, nested dicts alike, arrays of one dtype and equal, ``final_obs`` alike."""
    assert u.keys() == v.keys(), (where, set(u) ^ set(v))
    for k in u:
        if isinstance(u[k], dict):
            assert_same_infos(u[k], v[k], f"{where}{k}.")
            continue
        assert u[k].dtype == v[k].dtype, where + k
        if u[k].dtype == object:  # final_obs: an observation per copy that ended, None for the others
            assert [x is None for x in u[k]] == [y is None for y in v[k]], where + k
            for x, y in zip(u[k], v[k]):
                if x is not None:
                    assert x.dtype == y.dtype, where + k
                    np.testing.assert_array_equal(x, y, err_msg=where + k)
        else:
            np.testing.assert_array_equal(u[k], v[k], err_msg=where + k)


def assert_same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert len(x) == len(y)
        for u, v in zip(x, y):
            if isinstance(u, dict):
                assert_same_infos(u, v)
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


@pytest.mark.parametrize("autoreset_mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
@pytest.mark.parametrize(
    "kwargs",
    [
        {"max_steps": 20},
        {"max_steps": 25, "faults": FaultConfig(pose_noise=0.01, wheel_noise=0.05, neighbour_delay=2, latency=0.5)},
    ],
    ids=["paper", "faults"],
)
def test_each_autoreset_mode_equals_sync(autoreset_mode, kwargs):
    """Observations, rewards, flags and infos (``final_obs``, ``final_info`` included) as SyncVectorEnv's."""
    batched = rollout("vector_entry_point", steps=150, autoreset_mode=autoreset_mode, **kwargs)
    assert_same(batched, rollout("sync", steps=150, autoreset_mode=autoreset_mode.value, **kwargs))
    steps = [out for out in batched[1:] if len(out) == 5]
    ended = np.array([s[2] | s[3] for s in steps])
    assert np.array([s[2] for s in steps]).any() and np.array([s[3] for s in steps]).any()
    assert len({tuple(np.flatnonzero(c)) for c in ended.T}) > 1  # copies end at different times
    for (obs, _, term, trunc, infos), end in zip(steps, ended):
        if autoreset_mode == AutoresetMode.DISABLED or not end.any():
            assert "final_obs" not in infos and "final_info" not in infos
            continue
        assert infos["_final_obs"].tolist() == end.tolist() == infos["_final_info"].tolist()
        assert infos["final_info"]["_formation_error"].tolist() == end.tolist()
        assert infos["_formation_error"].all()  # every copy's info: the reset ones' from their reset
        penalty = formation_env.make_config().termination_penalty
        np.testing.assert_array_equal(infos["final_info"]["reward/termination"][term & ~trunc], penalty)
        for b in np.flatnonzero(end):
            assert infos["final_obs"][b].shape == obs[b].shape and not np.array_equal(infos["final_obs"][b], obs[b])
    if autoreset_mode == AutoresetMode.DISABLED:
        assert sum(len(out) == 2 for out in batched) == 1 + ended.any(axis=1).sum()  # a reset after each end


def test_same_step_is_next_step_without_the_extra_step():
    """A ``SAME_STEP`` copy's terminal observation and infos are those ``NEXT_STEP`` returns on the terminal step."""
    kwargs = {"max_steps": 15, "n": 3, "steps": 40, "scale": 0.0}  # zero actions: the same ends in both runs
    same = rollout("vector_entry_point", autoreset_mode="SameStep", **kwargs)
    nxt = rollout("vector_entry_point", **kwargs)
    obs, rew, term, trunc, infos = same[15]
    assert trunc.all() and set(infos) > {"final_obs", "final_info"}
    np.testing.assert_array_equal(np.stack(list(infos["final_obs"])), nxt[15][0])
    np.testing.assert_array_equal(rew, nxt[15][1])
    np.testing.assert_array_equal(obs, nxt[16][0])  # the reset observation, a step earlier
    np.testing.assert_array_equal(infos["final_info"]["pose"], nxt[15][4]["pose"])


def test_disabled_refuses_to_step_an_ended_copy():
    envs = FormationVectorEnv(num_envs=3, autoreset_mode=AutoresetMode.DISABLED, max_steps=4)
    envs.reset(seed=0)
    envs.reset(seed=7, options={"reset_mask": np.array([False, True, False])})
    for _ in range(3):
        envs.step(np.zeros((3, 12)))
    envs.reset(options={"reset_mask": np.array([True, False, True])})  # copies 0 and 2 start again
    *_, truncated, _ = envs.step(np.zeros((3, 12)))
    assert truncated.tolist() == [False, True, False]
    before = envs.batch.obs.copy(), envs.batch.steps.copy()
    with pytest.raises(RuntimeError, match=r"copies \[1\].*reset_mask"):
        envs.step(np.zeros((3, 12)))
    np.testing.assert_array_equal(envs.batch.obs, before[0])  # nothing stepped
    np.testing.assert_array_equal(envs.batch.steps, before[1])
    envs.reset(options={"reset_mask": np.array([False, True, False])})
    envs.step(np.zeros((3, 12)))
    assert envs.batch.steps.tolist() == [2, 1, 2]


def test_autoreset_mode_argument():
    for given in (AutoresetMode.SAME_STEP, "SameStep"):
        envs = gym.make_vec(formation_env.ENV_ID, num_envs=2, autoreset_mode=given)
        assert envs.autoreset_mode == envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
        assert envs.spec.kwargs["autoreset_mode"] == given
    assert FormationVectorEnv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP  # set per instance
    assert FormationVectorEnv(num_envs=1).metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    for bad in ("same_step", 1, None):
        with pytest.raises(ValueError, match="autoreset_mode: expected .*'SameStep'"):
            FormationVectorEnv(num_envs=1, autoreset_mode=bad)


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
    with pytest.raises(ValueError, match="render_mode: expected one of \\['rgb_array'\\]"):
        FormationVectorEnv(num_envs=1, render_mode="human")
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


def collect(env, n):
    """A few hundred frames of a TorchRL collector with random actions (closing ``env``); the episode ends seen."""
    import torch
    from torchrl.collectors import Collector

    collector = Collector(env, None, frames_per_batch=20 * n, total_frames=200 * n)
    frames, dones = 0, 0
    for batch in collector:
        assert batch["next", "observation"].shape == (n, 20, env.observation_spec["observation"].shape[-1])
        assert torch.isfinite(batch["next", "reward"]).all()
        frames += batch.numel()
        dones += int(batch["next", "done"].sum())
    collector.shutdown()
    assert frames == 200 * n
    return dones


@pytest.mark.parametrize("autoreset_mode", [AutoresetMode.SAME_STEP, "Disabled"])
def test_torchrl_gym_wrapper_over_make_vec(autoreset_mode):
    """TorchRL's GymWrapper takes the two modes it supports, passes its spec check, and collects true transitions."""
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install -e '.[torchrl]')")
    import torch
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    kwargs = {"max_steps": 30, "max_tracking_error": 0.5}  # terminations end copies apart

    def make():
        envs = gym.make_vec(
            formation_env.ENV_ID,
            num_envs=4,
            vectorization_mode="vector_entry_point",
            autoreset_mode=autoreset_mode,
            **kwargs,
        )
        return GymWrapper(envs, device="cpu")

    env = make()
    assert env.batch_size == torch.Size([4])
    check_env_specs(env, seed=0)
    assert collect(env, 4) > 4
    # a fresh env's rollout (TorchRL 0.15's SAME_STEP transform keeps the last step's observations across a
    # full reset() after a step where only some copies ended): the single envs' transitions, seeded as the
    # vector env seeds its copies, across episode ends (the terminal step's observation and reward, then
    # the reset observation)
    torch.manual_seed(0)
    env = make()
    env.set_seed(3)
    td = env.rollout(60, break_when_any_done=False)
    actions = td["action"].numpy()
    done = td["next", "done"][..., 0].numpy()
    assert done.any(axis=1).all() and len({tuple(np.flatnonzero(d)) for d in done}) > 1
    # where every copy ends on one step, TorchRL resets the SAME_STEP env once more (a full reset)
    twice = done.all(axis=0) & (AutoresetMode(autoreset_mode) == AutoresetMode.SAME_STEP)
    for b in range(4):
        single = formation_env.FormationGymEnv(**kwargs)
        single.reset(seed=3 + b)
        obs, _ = single.reset()  # set_seed resets with the seed, the rollout resets again
        for t in range(60):
            np.testing.assert_array_equal(td["observation"][b, t].numpy(), obs)
            obs, reward, term, trunc, _ = single.step(actions[b, t])
            np.testing.assert_array_equal(td["next", "observation"][b, t].numpy(), obs)
            assert td["next", "reward"][b, t, 0].item() == pytest.approx(reward, rel=1e-6, abs=1e-7)
            assert (td["next", "terminated"][b, t, 0].item(), td["next", "truncated"][b, t, 0].item()) == (term, trunc)
            for _ in range(int(term or trunc) + int(twice[t])):
                obs, _ = single.reset()
    env.close()


GYM_ENV_SCRIPT = """
import sys

import torch
from torchrl.collectors import Collector
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

import formation_env

if __name__ == "__main__":  # TorchRL spawns its workers: each imports this module (so formation_env), not this part
    env = GymEnv(sys.argv[1], num_envs=2, device="cpu", max_steps=30, max_tracking_error=0.5)
    assert env.batch_size == torch.Size([2])
    assert env.observation_spec["observation"].is_in(torch.zeros(env.observation_spec["observation"].shape))
    check_env_specs(env, seed=0)
    collector = Collector(env, None, frames_per_batch=40, total_frames=400)
    frames = dones = 0
    for batch in collector:
        assert torch.isfinite(batch["next", "reward"]).all()
        frames, dones = frames + batch.numel(), dones + int(batch["next", "done"].sum())
    collector.shutdown()
    assert frames == 400 and dones > 2, (frames, dones)
    print("ok")
"""


@pytest.mark.parametrize("env_id", [formation_env.ENV_ID, f"formation_env:{formation_env.ENV_ID}"])
def test_torchrl_gym_env_with_num_envs(env_id, tmp_path):
    """``GymEnv(ENV_ID, num_envs=N)``: TorchRL's own vector env, Gymnasium's AsyncVectorEnv of single envs.

    Its spec check fills the terminal observations of the copies that did not end with zeros, which the
    observation bounds hold. Its workers are spawned processes, which know the id once they import
    formation_env: a script that imports it does (the plain id); else ``"formation_env:" + ENV_ID`` makes
    Gymnasium import it (the script then does not). Run as a script: pytest's main module imports neither.
    """
    pytest.importorskip("torchrl", reason="TorchRL is not installed (pip install -e '.[torchrl]')")
    script = tmp_path / "gym_env_num_envs.py"
    text = GYM_ENV_SCRIPT if ":" not in env_id else GYM_ENV_SCRIPT.replace("import formation_env\n", "")
    script.write_text(text)
    out = subprocess.run([sys.executable, str(script), env_id], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr[-3000:]


def render_envs(n=3, **kwargs):
    """Ours and SyncVectorEnv over the Gymnasium view, both rendering, seeded alike and stepped alike past episode ends."""
    ours = FormationVectorEnv(num_envs=n, render_mode="rgb_array", **kwargs)
    sync = gym.vector.SyncVectorEnv([lambda: formation_env.FormationGymEnv(render_mode="rgb_array", **kwargs)] * n)
    rng = np.random.default_rng(0)
    for envs in (ours, sync):
        envs.reset(seed=4)
    for _ in range(9):
        action = rng.uniform(-1, 1, ours.action_space.shape).astype(np.float32)
        for envs in (ours, sync):
            envs.step(action)
    return ours, sync


def test_render_each_copy_as_a_single_env():
    ours, sync = render_envs(max_steps=8)  # every copy ended on step 8 and restarted on step 9
    assert FormationVectorEnv.metadata["render_modes"] == ["rgb_array"] and ours.render_mode == "rgb_array"
    frames, expected = ours.render(), sync.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    for frame, want in zip(frames, expected):
        assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
        np.testing.assert_array_equal(frame, want)  # pixel for pixel the single env's frame in that state
    np.testing.assert_array_equal(ours.render(env_index=1), expected[1])
    assert not np.array_equal(frames[0], frames[1])  # copies in different states
    for bad in (-1, 3, 1.0, True, "0"):
        with pytest.raises(ValueError, match=r"env_index: expected an integer in \[0, 2\]"):
            ours.render(env_index=bad)
    ours.close()
    sync.close()
    with pytest.raises(RuntimeError, match="after close"):
        ours.render(env_index=0)
    plain = FormationVectorEnv(num_envs=2)
    plain.reset(seed=0)
    assert plain.render() is None and plain.render(env_index=1) is None
    with pytest.raises(RuntimeError, match="before reset"):
        FormationVectorEnv(num_envs=2, render_mode="rgb_array").render(env_index=0)
    envs = gym.make_vec(
        formation_env.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", render_mode="rgb_array"
    )
    envs.reset(seed=0)
    assert len(envs.render()) == 2


def test_a_closed_vector_env_refuses_later_calls():
    envs = gym.make_vec(formation_env.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    envs.close()
    with pytest.raises(RuntimeError, match="after close"):
        envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))
    with pytest.raises(RuntimeError, match="after close"):
        envs.reset(seed=1)
