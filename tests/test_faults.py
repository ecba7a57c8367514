"""Env faults: off by default, seeded, each doing exactly what it says, validated."""

import numpy as np
import pytest

from formation_env import parallel_env
from formation_env.core.model.injected_faults import REST_ACTION, FaultConfig
from formation_env.core.model.layout import PHI_E, THETA_E, X_E, Y_E


def run(steps=40, seed=0, actions=None, **kwargs):
    """Observations, wheel speeds and poses of ``steps`` steps under fixed random actions."""
    env = parallel_env(max_tracking_error=1e6, **kwargs)
    rng = np.random.default_rng(5)
    acts = rng.uniform(-0.3, 0.6, (steps, env.config.n_robots, 4)) if actions is None else actions
    obs, infos = env.reset(seed=seed)
    o, w, p = [np.stack([obs[a] for a in env.possible_agents])], [], []
    for k in range(steps):
        obs, _, _, _, infos = env.step(dict(zip(env.possible_agents, acts[k])))
        o.append(np.stack([obs[a] for a in env.possible_agents]))
        w.append(np.stack([infos[a]["wheel_speeds"] for a in env.possible_agents]))
        p.append(np.stack([infos[a]["pose"] for a in env.possible_agents]))
    return np.array(o, dtype=np.float64), np.array(w), np.array(p), env


def test_no_faults_change_nothing():
    base = run()
    for faults in (None, FaultConfig(), {}):
        other = run(faults=faults)
        for a, b in zip(base[:3], other[:3]):
            np.testing.assert_array_equal(a, b)


def test_pose_and_heading_noise_touch_only_the_observation():
    true, wheels, poses, _ = run(steps=200)
    seen, wheels_n, poses_n, _ = run(steps=200, faults={"pose_noise": 0.02, "heading_noise": 0.01})
    np.testing.assert_array_equal(poses, poses_n)  # the robots move the same: only what they see differs
    d = seen - true
    assert np.std(d[..., [X_E, Y_E]]) == pytest.approx(0.02, rel=0.1)
    wrap = lambda a: (a + np.pi) % (2 * np.pi) - np.pi  # noqa: E731
    np.testing.assert_allclose(wrap(d[..., PHI_E] - d[..., THETA_E]), 0.0, atol=1e-6)  # one heading error shifts both
    assert np.std(wrap(d[..., THETA_E])) == pytest.approx(0.01, rel=0.1)
    untouched = np.ones(true.shape[-1], bool)
    untouched[[X_E, Y_E, PHI_E, THETA_E]] = False
    np.testing.assert_array_equal(seen[..., untouched], true[..., untouched])


def test_neighbour_delay_and_noise():
    true, *_, env = run(steps=30)
    layout = env.layout
    part = np.concatenate([np.arange(layout.slot(k).start, layout.slot(k).stop) for k in range(layout.n_slots)])
    delayed, *_ = run(steps=30, faults={"neighbour_delay": 3})
    np.testing.assert_array_equal(delayed[3:][..., part], true[:-3][..., part])
    np.testing.assert_array_equal(
        delayed[:3][..., part], np.broadcast_to(true[0][..., part], (3,) + true.shape[1:2] + part.shape)
    )
    np.testing.assert_array_equal(delayed[..., : part[0]], true[..., : part[0]])  # the own part is current
    noisy, *_ = run(steps=30, faults={"neighbour_noise": 0.05})
    unused = layout.slot(1)  # robots 0 and 2 of the chain have one neighbour: their slot 1 stays empty
    assert np.all(noisy[:, [0, 2], unused.start : unused.stop] == 0.0)
    err = layout.slot_field("formation_error")
    assert np.std(noisy[:, 1, err] - true[:, 1, err]) == pytest.approx(0.05, rel=0.2)


@pytest.mark.parametrize(
    "faults",
    [
        {"pose_noise": 2.0, "heading_noise": 3.0},
        {"neighbour_noise": 5.0, "neighbour_delay": 2},
        {"pose_noise": 0.5, "neighbour_noise": 0.5, "wheel_noise": 1.0, "latency": 1.5},
    ],
)
def test_observations_under_sensing_noise_stay_in_the_space(faults):
    """The noise is truncated at NOISE_TRUNCATION standard deviations and the bounds widen by as much."""
    env = parallel_env(faults=faults, max_steps=60)
    space, rng = env.observation_space("robot_0"), np.random.default_rng(1)
    obs, _ = env.reset(seed=2)
    plain = parallel_env(max_steps=60).observation_space("robot_0")
    widened = space.high > plain.high
    seen_beyond = np.zeros(len(widened), bool)  # entries seen beyond the noise-free bounds (the test can fail)
    for _ in range(400):
        for o in obs.values():
            assert space.contains(o), [n for n, v, h in zip(env.observation_labels, o, space.high) if abs(v) > h]
            seen_beyond |= np.abs(o) > plain.high
        obs, *_ = env.step({a: rng.uniform(-1, 1, 4) for a in env.agents}) if env.agents else env.reset()[:1]
    assert seen_beyond.any() and not (seen_beyond & ~widened).any()


def test_the_noise_is_truncated_at_its_bound():
    from formation_env.core.model.injected_faults import NOISE_TRUNCATION, FaultModel

    env = parallel_env(faults={"pose_noise": 1.0})
    model = FaultModel(env.config.faults, env.layout, 1, 3, env.config.wheel_speed_limit)
    noise = model._noise(1.0, (200_000,))
    assert np.abs(noise).max() == NOISE_TRUNCATION and np.std(noise) == pytest.approx(1.0, rel=0.01)


def test_wheel_noise_is_applied_within_the_limits():
    steps = 200
    acts = np.tile(np.array([0.2, -0.3, 0.1, 0.0]), (steps, 3, 1))
    _, wheels, _, env = run(steps=steps, actions=acts, faults={"wheel_noise": 0.1})
    commanded = acts[..., :3] * env.config.wheel_speed_limit
    assert np.std(wheels - commanded) == pytest.approx(0.1, rel=0.1)
    assert np.abs(wheels).max() <= env.config.wheel_speed_limit
    big, *_ = run(steps=50, actions=np.ones((50, 3, 4)), faults={"wheel_noise": 1.0})
    assert np.abs(big).max() > 0  # (observations finite under saturating noise)
    assert np.isfinite(big).all()


def test_whole_periods_of_latency_shift_the_actions():
    steps, lag = 25, 2
    acts = np.random.default_rng(1).uniform(-0.5, 0.5, (steps, 3, 4))
    late = run(steps=steps, actions=acts, faults={"latency": float(lag)})
    shifted = np.concatenate([np.broadcast_to(REST_ACTION, (lag, 3, 4)), acts[:-lag]])
    early = run(steps=steps, actions=shifted)
    for a, b in zip(late[:3], early[:3]):
        np.testing.assert_array_equal(a, b)


def test_a_fraction_of_a_period_of_latency_splits_the_period():
    """From rest, forward wheels with half a period of latency move a robot half as far in the first step."""
    forward = np.array([np.cos(np.pi / 6), -np.cos(np.pi / 6), 0.0])  # eq. (6) for (u, v, omega) = (1, 0, 0)
    acts = np.tile(np.concatenate([0.3 * forward, [0.0]]), (2, 3, 1))
    _, _, p0, _ = run(steps=2, actions=acts)
    _, _, p1, _ = run(steps=2, actions=acts, faults={"latency": 0.5})
    _, _, rest, _ = run(steps=1, actions=np.broadcast_to(REST_ACTION, (1, 3, 4)).copy())
    step0 = np.linalg.norm(p0[0, :, :2] - rest[0, :, :2], axis=-1)
    step1 = np.linalg.norm(p1[0, :, :2] - rest[0, :, :2], axis=-1)
    np.testing.assert_allclose(step1, 0.5 * step0, rtol=1e-9)
    assert step0.min() > 0.01


def test_faults_are_seeded_by_the_episode():
    kw = {"faults": {"pose_noise": 0.01, "wheel_noise": 0.05, "neighbour_noise": 0.01}}
    a, b, c = run(seed=3, **kw), run(seed=3, **kw), run(seed=4, **kw)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[1], c[1])


@pytest.mark.parametrize(
    "faults, match",
    [
        ({"pose_noise": -0.1}, "faults.pose_noise"),
        ({"latency": float("nan")}, "faults.latency"),
        ({"neighbour_delay": 1.5}, "faults.neighbour_delay"),
        ({"bogus": 1}, "unknown key"),
        ("noisy", "faults: expected"),
    ],
)
def test_bad_faults_are_refused(faults, match):
    with pytest.raises(ValueError, match=match):
        parallel_env(faults=faults)


def test_latency_jitter_delays_each_period_by_a_random_part():
    """From rest, a forward command under jitter moves a robot between 0.5 and 1 of its undelayed step."""
    forward = np.array([np.cos(np.pi / 6), -np.cos(np.pi / 6), 0.0])
    acts = np.tile(np.concatenate([0.3 * forward, [0.0]]), (30, 3, 1))
    _, _, rest, _ = run(steps=1, actions=np.broadcast_to(REST_ACTION, (1, 3, 4)).copy())
    _, _, p0, _ = run(steps=1, actions=acts[:1])
    _, _, p1, _ = run(steps=30, actions=acts, faults={"latency_jitter": 0.5})
    ratio = np.linalg.norm(p1[0, :, :2] - rest[0, :, :2], axis=-1) / np.linalg.norm(
        p0[0, :, :2] - rest[0, :, :2], axis=-1
    )
    assert np.all((ratio > 0.5) & (ratio < 1.0)) and np.ptp(ratio) < 1e-9  # one draw per period, shared by the robots
    again = run(steps=30, actions=acts, faults={"latency_jitter": 0.5})
    np.testing.assert_array_equal(again[2], p1)  # seeded by the episode
    with pytest.raises(ValueError, match="faults.latency_jitter"):
        parallel_env(faults={"latency": 0.6, "latency_jitter": 0.5})
