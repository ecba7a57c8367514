"""Closed-loop runs of the simple feedback policy that must succeed."""

import numpy as np
import pytest

from controllers import FeedbackPolicy
from formation_env import parallel_env
from formation_env.rollout import run_episode


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_feedback_keeps_robots_within_0_1_m_of_their_reference_on_a_line(seed):
    env = parallel_env(scenario="line-triangle", max_steps=200)
    policy = FeedbackPolicy(env)
    obs, _ = env.reset(seed=seed)
    worst = []
    while env.agents:
        obs, _, term, _, _ = env.step(policy.act(obs))
        assert not any(term.values())
        worst.append(max(np.hypot(o[0], o[1]) for o in obs.values()))  # distance to the reference pose
    worst = np.array(worst)
    assert worst[0] > 0.1  # it starts away from the reference ...
    assert worst[int(5.0 / 0.12) :].max() < 0.1  # ... and after 5 s every robot stays within 0.1 m


def test_feedback_holds_the_flexible_triangle_on_the_paper_ellipse():
    env = parallel_env()
    ep = run_episode(env, FeedbackPolicy(env), seed=0)
    assert not ep.terminated
    k = int(10.0 / env.config.dt)
    assert ep.metrics["formation_error"][k:].max() < 0.05
    assert ep.metrics["cross_track_error"][k:].max() < 0.05
    speed = ep.metrics["speed"][k:].mean(axis=0)
    assert speed[1] < min(speed[0], speed[2])  # R2 (q = +0.4, inside the loop) is the slow one
    assert ep.formation_time() is not None


def test_feedback_on_a_bigger_formation_and_a_self_crossing_path():
    for scenario in ("ellipse-chain-6", "figure8-column"):
        env = parallel_env(scenario=scenario)
        ep = run_episode(env, FeedbackPolicy(env), seed=3)
        k = int(10.0 / env.config.dt)
        assert not ep.terminated, scenario
        assert ep.metrics["formation_error"][k:].max() < 0.05, scenario


def _law(policy, obs, q):
    """The module docstring's law written with numpy: the reference the compiled loop must reproduce."""
    from formation_env.core.model.layout import KAPPA, THETA_E, X_E, Y_E, ObservationLayout

    g, cfg, geometry = policy.gains, policy.config, policy.geometry
    x_e, y_e, theta_e, kappa = obs[:, X_E], obs[:, Y_E], obs[:, THETA_E], obs[:, KAPPA]
    layout = ObservationLayout.of(cfg.preview, cfg.observation_degree)
    mask, error = layout.slot_field("mask"), layout.slot_field("formation_error")
    e_sum = np.sum(obs[:, mask] * obs[:, error], axis=1)
    s_dot = np.clip(cfg.speed - g.k_formation * e_sum + g.k_virtual * x_e, 0.0, cfg.virtual_speed_limit)
    speed = np.maximum(s_dot * (1.0 - kappa * q) - g.k_along * x_e, 0.0)
    beta = -np.arctan(g.k_lateral * y_e) - theta_e
    twist = np.stack([speed * np.cos(beta), speed * np.sin(beta), kappa * s_dot - g.k_heading * theta_e], axis=-1)
    wheels = geometry.saturate(geometry.wheels_from_twist(twist)) / cfg.wheel_speed_limit
    return np.concatenate([wheels, (2.0 * s_dot / cfg.virtual_speed_limit - 1.0)[:, None]], axis=1)


def test_the_compiled_law_is_the_documented_one_on_any_observation_and_any_live_team():
    env = parallel_env(scenario="ellipse-chain-6")
    policy = FeedbackPolicy(env)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    saturated = 0
    for _ in range(50):
        live = [a for a in env.possible_agents if rng.random() < 0.8] or ["robot_2"]
        noisy = {a: obs[a] + rng.normal(0.0, 2.0, obs[a].shape).astype(np.float32) for a in live}
        acted = policy.act(noisy)
        assert list(acted) == live
        index = [env.possible_agents.index(a) for a in live]
        want = _law(policy, np.stack([noisy[a] for a in live]).astype(np.float64), policy.q[index])
        np.testing.assert_allclose(np.stack([acted[a] for a in live]), want, rtol=0, atol=1e-6)
        saturated += int(np.isclose(np.abs(want[:, :3]).max(axis=1), 1.0).sum())
    assert saturated > 0  # the wheel limit was reached, so the uniform scaling was compared too


def test_the_law_refuses_observations_of_another_layout_and_acts_for_nobody_when_nobody_is_there():
    env = parallel_env()
    policy = FeedbackPolicy(env)
    obs, _ = env.reset(seed=0)
    assert policy.act({}) == {}
    rows = np.stack([obs[a] for a in env.possible_agents])
    with pytest.raises(ValueError, match=r"obs: expected shape \(3, 22\)"):
        policy.actions(rows[:, :-1])
    with pytest.raises(ValueError, match=r"obs: expected shape \(2, 22\)"):
        policy.actions(rows, ["robot_0", "robot_2"])
