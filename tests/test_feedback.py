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
