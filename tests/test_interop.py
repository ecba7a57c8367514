"""Hand-offs to the RL stacks: PettingZoo's AEC form and checkers, keyword probing, bounds, TorchRL, RLlib."""

import subprocess
import sys

import gymnasium
import hypothesis.strategies as st
import matplotlib
import numpy as np
import pettingzoo
import pytest
from hypothesis import given, settings
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, render_test, seed_test

import formation_env
from formation_env import ENV_ID, ConfigKeywordError, FormationParallelEnv, omni_formation_v1
from formation_env.core.model.layout import STATE_FIELDS

matplotlib.use("Agg")


def test_pettingzoo_module_layout_and_aec_checkers():
    assert formation_env.env is omni_formation_v1.env and formation_env.parallel_env is omni_formation_v1.parallel_env
    max_cycles_test(formation_env)
    max_cycles_test(omni_formation_v1)
    api_test(formation_env.env(), num_cycles=300)
    api_test(formation_env.raw_env(scenario="circle-square", max_steps=40), num_cycles=100)
    seed_test(formation_env.env, num_cycles=100)
    render_test(formation_env.env)
    parallel_api_test(omni_formation_v1.parallel_env(scenario="figure8-column", max_steps=40), num_cycles=100)


NO_REGISTRY = pytest.mark.skipif(
    not hasattr(pettingzoo, "make"), reason="PettingZoo < 1.27 has no registry (pettingzoo.register, pettingzoo.make)"
)


@NO_REGISTRY
def test_both_forms_are_registered():
    aec = pettingzoo.make("aec", ENV_ID, n_robots=2, max_cycles=5)
    assert isinstance(aec, pettingzoo.AECEnv) and aec.unwrapped.possible_agents == ["robot_0", "robot_1"]
    assert isinstance(pettingzoo.make("parallel", ENV_ID), FormationParallelEnv)
    aec.reset(seed=0)
    steps = 0
    for _agent in aec.agent_iter():
        _, _, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else np.zeros(4, dtype=np.float32))
        steps += 1
    assert steps == 5 * 2 + 2  # five rounds of two robots, then each finished robot steps out


def test_the_retired_v0_id_points_at_v1():
    # v1 collects v0's numeric changes (formation_env.omni_formation_v1's version history): the old id is refused
    # by both registries, naming the new version, rather than served with different numbers
    assert ENV_ID.endswith("-v1")
    with pytest.raises(gymnasium.error.DeprecatedEnv, match="OmniFormation-v1"):
        gymnasium.make("formation_env/OmniFormation-v0")
    if hasattr(pettingzoo, "register"):
        with pytest.raises(Exception, match="Available version: v1"):
            pettingzoo.make("parallel", "formation_env/OmniFormation-v0")


def test_the_package_imports_without_a_pettingzoo_registry():
    # PettingZoo 1.26.1 (the lowest release supported, AgileRL's) has no pettingzoo.register: the import skips the
    # registration and everything else works. Here with the registry removed, in a process of its own.
    code = (
        "import pettingzoo\n"
        "for name in ('register', 'make', 'parallel_registry', 'aec_registry'):\n"
        "    if hasattr(pettingzoo, name): delattr(pettingzoo, name)\n"
        "import gymnasium, formation_env\n"
        "assert not hasattr(pettingzoo, 'register')\n"
        "assert formation_env.ENV_ID in gymnasium.registry\n"
        "assert formation_env.parallel_env(n_robots=2).possible_agents == ['robot_0', 'robot_1']\n"
        "assert formation_env.env().possible_agents == ['robot_0', 'robot_1', 'robot_2']\n"
        "print('ok')\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


def test_aec_form_matches_the_parallel_env():
    par, aec = formation_env.parallel_env(), formation_env.env()
    obs, _ = par.reset(seed=3)
    aec.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(20):
        # small wheel speeds, virtual vehicles at rest: the episode outlasts the comparison
        actions = {a: np.append(rng.uniform(-0.2, 0.2, 3), -1.0).astype(np.float32) for a in par.agents}
        for a in par.agents:
            aec.step(actions[a])
        obs, rew, *_ = par.step(actions)
        for a in par.possible_agents:
            np.testing.assert_array_equal(aec.observe(a), obs[a])
            assert aec.rewards[a] == rew[a]
    assert par.agents and aec.agents  # still running: all 20 steps compared


@pytest.mark.parametrize(
    "make",
    [
        lambda: formation_env.parallel_env(frameskip=4),
        lambda: FormationParallelEnv(frameskip=4),
        lambda: formation_env.env(frameskip=4),
        lambda: gymnasium.make(ENV_ID, frameskip=4),
        pytest.param(lambda: pettingzoo.make("parallel", ENV_ID, frameskip=4), marks=NO_REGISTRY),
    ],
)
def test_unknown_keywords_are_type_and_value_errors_naming_them(make):
    with pytest.raises(ConfigKeywordError, match="frameskip") as info:
        make()
    assert isinstance(info.value, TypeError) and isinstance(info.value, ValueError)


def test_render_ignores_a_positional_mode():
    env = formation_env.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render("rgb_array")  # as RLlib's ParallelPettingZooEnv calls it
    assert frame.ndim == 3 and frame.dtype == np.uint8
    assert formation_env.parallel_env().render("human") is None
    env.close()


@settings(max_examples=25, deadline=None)
@given(
    scenario=st.sampled_from(sorted(formation_env.SCENARIOS)),
    max_tracking_error=st.floats(0.2, 3.0),
    speed=st.floats(0.05, 1.0),
    s_dot_factor=st.one_of(st.none(), st.floats(1.0, 3.0)),  # s_dot_max >= speed (the config requires it)
    wheel_speed_limit=st.floats(0.3, 3.0),
    dt=st.floats(0.02, 0.25),  # a step stays below a tenth of the shortest path (the config requires it)
    init_position_noise=st.floats(0.0, 1.5),
    bang_bang=st.booleans(),
    seed=st.integers(0, 2**31),
)
def test_observations_stay_inside_finite_bounds(scenario, bang_bang, seed, s_dot_factor, **kwargs):
    s_dot_max = None if s_dot_factor is None else s_dot_factor * kwargs["speed"]
    env = formation_env.parallel_env(scenario=scenario, max_steps=150, s_dot_max=s_dot_max, **kwargs)
    space = env.observation_space("robot_0")
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    for _ in range(500):  # across terminations, truncations and resets
        for a, o in obs.items():
            outside = [n for n, v, lo, hi in zip(env.observation_labels, o, space.low, space.high) if not lo <= v <= hi]
            assert space.contains(o), (a, outside)
        if not env.agents:
            obs, _ = env.reset()
            continue
        if bang_bang:  # the corners of the action box: the fastest wheels, the extreme virtual-vehicle speeds
            actions = {a: rng.choice([-1.0, 1.0], 4) for a in env.agents}
        else:  # beyond the box too (clipped)
            actions = {a: rng.uniform(-1.5, 1.5, 4) for a in env.agents}
        obs, *_ = env.step(actions)


def test_bounds_are_those_of_the_paper_scenario():
    env = formation_env.parallel_env()
    space, labels = env.observation_space("robot_0"), env.observation_labels
    bounds = {name: (float(lo), float(hi)) for name, lo, hi in zip(labels, space.low, space.high)}
    assert bounds["progress"] == (0.0, 1.0) and bounds["neighbour_0.mask"] == (0.0, 1.0)
    assert bounds["s_dot"] == pytest.approx((0.0, 0.8)) and bounds["neighbour_1.s_dot"] == pytest.approx((0.0, 0.8))
    # the ellipse's curvature runs from b / a^2 to a / b^2, and u_r = u_o (1 - kappa q) with q = +-0.4 from
    # 0.4 (1 - 1.5 0.4) up; every box holds 0 (vector wrappers fill the copies that did not end with zeros),
    # so both start at 0
    assert env.sim.path.min_curvature == pytest.approx(1.0 / 1.5**2, rel=1e-4)
    assert bounds["kappa"] == pytest.approx((0.0, 1.5), rel=1e-4) and bounds["kappa_ahead_0.3m"] == bounds["kappa"]
    assert bounds["u_r"] == pytest.approx((0.0, 0.4 * (1 + 1.5 * 0.4)), rel=1e-4)
    assert np.all(space.low <= 0.0) and np.all(space.high >= 0.0) and space.contains(np.zeros_like(space.low))
    # termination at 1.5 m plus one step of the fastest robot and virtual vehicle
    assert 1.5 < bounds["x_e"][1] < 2.0 and bounds["x_e"][0] == -bounds["x_e"][1]
    # closed path: arc-length differences wrap into half the length
    length = env.sim.path.length
    assert bounds["neighbour_0.formation_error"][1] == pytest.approx(0.5 * length, rel=1e-5)


@settings(max_examples=15, deadline=None)
@given(
    scenario=st.sampled_from(sorted(formation_env.SCENARIOS)),
    max_tracking_error=st.floats(0.2, 3.0),
    speed=st.floats(0.05, 1.0),
    wheel_speed_limit=st.floats(0.3, 3.0),
    init_position_noise=st.floats(0.0, 1.5),
    seed=st.integers(0, 2**31),
)
def test_the_state_stays_inside_finite_bounds(scenario, seed, **kwargs):
    env = formation_env.parallel_env(scenario=scenario, max_steps=100, **kwargs)
    space = env.state_space
    assert np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    assert np.all(space.low <= 0.0) and np.all(space.high >= 0.0)
    labels = [f"robot_{i}.{f}" for i in range(env.config.n_robots) for f in STATE_FIELDS]
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(300):  # across terminations, truncations and resets, at the action box's corners
        state = env.state()
        assert space.contains(state), [
            n for n, v, lo, hi in zip(labels, state, space.low, space.high) if not lo <= v <= hi
        ]
        if not env.agents:
            env.reset()
            continue
        env.step({a: rng.choice([-1.0, 1.0], 4) for a in env.agents})


def test_the_state_bounds_are_those_of_the_paper_scenario_and_hold_after_a_reset_to_far_headings():
    env = formation_env.parallel_env()
    low, high = env.state_space.low.reshape(3, -1), env.state_space.high.reshape(3, -1)
    bounds = {f: (float(lo), float(hi)) for f, lo, hi in zip(STATE_FIELDS, low[0], high[0])}
    assert bounds["theta"] == pytest.approx((-np.pi, np.pi)) and bounds["nu_1"] == pytest.approx((-1.9, 1.9))
    assert bounds["s"] == pytest.approx((0.0, env.sim.path.length), abs=1e-4)
    assert bounds["s_dot"] == pytest.approx((0.0, 0.8), abs=1e-5)
    assert 3.0 < bounds["x"][1] < 4.5 and bounds["x"][0] == pytest.approx(
        -bounds["x"][1]
    )  # the ellipse a = 1.5 m + reach
    start = env.sim.initial_state(np.random.default_rng(0))
    start["poses"][:, 2] += 20.0  # headings given beyond pi are wrapped
    env.reset(options=start)
    assert env.state_space.contains(env.state())
