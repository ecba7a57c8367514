"""The PettingZoo env and the Gymnasium view: ecosystem checkers, determinism, validation, episode ends."""

import warnings

import gymnasium
import numpy as np
import pettingzoo
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test, parallel_seed_test, state_test

import formation_env
from formation_env import ENV_ID, FormationParallelEnv, parallel_env
from formation_env.batch import FormationBatch
from formation_env.core.model.kinematics import offset_point
from formation_env.core.model.layout import PROGRESS, U_R, X_E


def random_actions(env, rng):
    return {a: rng.uniform(-1, 1, 4).astype(np.float32) for a in env.agents}


def test_pettingzoo_api_and_seed_tests():
    parallel_api_test(parallel_env(), num_cycles=300)
    parallel_api_test(parallel_env(scenario="circle-square", max_steps=50), num_cycles=100)
    parallel_seed_test(lambda: parallel_env(), num_cycles=100)


def test_pettingzoo_state_test_passes_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an unbounded state space is one of its warnings
        state_test(formation_env.env(), parallel_env(), num_cycles=50)


def test_registries_give_both_views():
    if hasattr(pettingzoo, "make"):  # PettingZoo 1.27 and later (1.26.1, the lowest supported, has no registry)
        par = pettingzoo.make("parallel", ENV_ID)
        assert isinstance(par, FormationParallelEnv)
        small = pettingzoo.make("parallel", ENV_ID, n_robots=2, max_cycles=7)
        assert small.config.max_steps == 7 and small.config.n_robots == 2
    else:
        par = parallel_env()
    assert par.possible_agents == ["robot_0", "robot_1", "robot_2"]
    env = gymnasium.make(ENV_ID)
    assert env.observation_space.shape == (3 * len(par.observation_labels),)
    assert env.action_space.shape == (12,)
    env.close()


def test_gymnasium_and_sb3_checkers():
    gym_check_env(gymnasium.make(ENV_ID).unwrapped, skip_render_check=True)
    gym_check_env(formation_env.FormationGymEnv(scenario="line-triangle"), skip_render_check=True)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3.check_env(formation_env.FormationGymEnv(), warn=True)


def rollout(seed, steps=200, **kwargs):
    env = parallel_env(max_steps=steps, **kwargs)
    rng = np.random.default_rng(123)
    obs, _ = env.reset(seed=seed)
    frames = [np.concatenate([obs[a] for a in env.possible_agents])]
    states = [env.state()]
    while env.agents:
        obs, rew, *_ = env.step({a: 0.3 * rng.uniform(-1, 1, 4) + [0, 0, 0, 0] for a in env.agents})
        frames.append(np.concatenate([obs[a] for a in env.possible_agents] + [list(rew.values())]))
        states.append(env.state())
    return np.concatenate([np.concatenate(frames), np.concatenate(states)])


def test_same_seed_same_episode_bit_for_bit():
    a, b = rollout(seed=7), rollout(seed=7)
    assert a.shape == b.shape and a.shape[0] > 1000
    assert np.array_equal(a, b)
    assert not np.array_equal(a[:200], rollout(seed=8)[:200])


def test_observation_matches_labels_bounds_and_reward_terms():
    env = parallel_env()
    obs, infos = env.reset(seed=0)
    space = env.observation_space("robot_0")
    assert space.shape == (len(env.observation_labels),) == obs["robot_0"].shape
    rng = np.random.default_rng(0)
    for _ in range(150):
        if not env.agents:
            obs, infos = env.reset()
        obs, rew, term, trunc, infos = env.step(random_actions(env, rng))
        for a in obs:
            assert space.contains(obs[a]), a
            terms = [infos[a][f"reward/{k}"] for k in ("state", "input", "formation", "termination")]
            assert min(terms) >= 0
            assert rew[a] == pytest.approx(-sum(terms))
            assert np.all(np.abs(infos[a]["wheel_speeds"]) <= 1.9 + 1e-12)


def test_infos_are_flat_with_the_same_keys_and_shapes_every_step():
    env = parallel_env(max_steps=30)
    expected = [
        "reward/state",
        "reward/input",
        "reward/formation",
        "reward/termination",
        "formation_error",
        "cross_track_error",
        "heading_error",
        "speed_error",
        "speed",
        "wheel_speeds",
        "pose",
    ]
    _, infos = env.reset(seed=0)
    rng = np.random.default_rng(0)
    seen, resets = [], 0
    for _ in range(80):  # across episode ends and resets
        for a in env.possible_agents:
            assert list(infos[a]) == expected
            seen.append([(type(v), np.shape(v)) for v in infos[a].values()])
        if not env.agents:
            _, infos = env.reset()
            resets += 1
        else:
            _, _, _, _, infos = env.step(random_actions(env, rng))
    assert resets >= 2 and all(row == seen[0] for row in seen)
    assert [t for t, _ in seen[0]] == [float] * 9 + [np.ndarray] * 2
    assert [shape for _, shape in seen[0]][-2:] == [(3,), (3,)]


def test_reward_is_the_stage_cost_of_eq_10():
    env = parallel_env(edges=((0, 1, -0.4), (1, 2, -0.4)))
    s = np.array([1.0, 0.5, 0.3])  # e_01 = 0.1, e_12 = -0.2
    ref = formation_env.core.model.config.FormationConfig().resolved_path.evaluate(s)
    q = np.array([-0.4, 0.4, -0.4])
    poses = np.stack([ref[:, 0] - q * np.sin(ref[:, 2]), ref[:, 1] + q * np.cos(ref[:, 2]), ref[:, 2]], axis=1)
    env.reset(options={"poses": poses, "s": s})
    obs, _, _, _, infos = env.step({a: np.array([0, 0, 0, -1.0]) for a in env.agents})  # stand still
    # robot 1 has both edges: W (0.1^2 + 0.2^2) dt
    assert infos["robot_1"]["reward/formation"] == pytest.approx(0.05 * (0.01 + 0.04) * 0.12, rel=1e-6)
    assert infos["robot_0"]["reward/formation"] == pytest.approx(0.05 * 0.01 * 0.12, rel=1e-6)
    # at rest on the reference: only eta = -u_r is non-zero in the state part
    u_r = obs["robot_0"][U_R]
    assert infos["robot_0"]["reward/state"] == pytest.approx(0.05 * u_r**2 * 0.12, rel=1e-5)


def test_progress_stays_bounded_over_many_laps():
    env = parallel_env(max_steps=2000, speed=1.0, max_tracking_error=1e6)
    env.reset(seed=0)
    stay = {a: np.array([0, 0, 0, 1.0]) for a in env.agents}  # virtual vehicles at 2 m/s, robots idle
    for _ in range(2000):
        obs, *_ = env.step(stay)
        assert 0.0 <= obs["robot_0"][PROGRESS] < 1.0
    assert env.sim.s.max() < env.sim.path.length


def test_termination_when_a_robot_strays_and_truncation_at_max_steps():
    env = parallel_env(max_tracking_error=0.5, max_steps=5)
    start = env.sim.initial_state(np.random.default_rng(0))
    x, y = _offset_points(env, start["s"])
    start["poses"][:, :2] = np.column_stack([x, y])
    start["poses"][1, :2] += 0.3  # 0.42 m from its reference, and driving away at 1 m/s: 0.59 m after a step
    theta = start["poses"][1, 2]
    away = np.array([np.cos(theta) + np.sin(theta), np.cos(theta) - np.sin(theta)]) / np.sqrt(2.0)  # (1, 1) / sqrt 2
    actions = {a: np.zeros(4) for a in env.possible_agents}
    actions["robot_1"][:3] = env.sim.geometry.wheels_from_twist(np.array([*away, 0.0])) / env.config.wheel_speed_limit
    env.reset(options=start)
    obs, rew, term, trunc, infos = env.step(actions)
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    assert infos["robot_0"]["reward/termination"] == 1.0 and rew["robot_0"] < -1.0
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    env.reset(seed=0)
    for _ in range(5):
        _, _, term, trunc, _ = env.step({a: np.zeros(4) for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []


def test_reset_options_set_the_state_exactly():
    env = parallel_env(max_tracking_error=5.0)  # poses up to 5 m from their reference points
    poses = np.array([[0.0, 0.0, 0.1], [0.5, 0.2, -0.3], [1.0, -0.5, 2.0]])
    env.reset(options={"poses": poses, "s": [0.0, 0.1, 0.2]})
    np.testing.assert_allclose(env.state().reshape(3, 11)[:, :3], poses, atol=1e-6)
    np.testing.assert_allclose(env.sim.s[0], [0.0, 0.1, 0.2])


@settings(max_examples=25, deadline=None)
@given(scale=st.floats(0.0, 100.0), seed=st.integers(0, 10_000))
def test_wheel_limits_hold_for_any_action(scale, seed):
    env = parallel_env()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    _, _, _, _, infos = env.step({a: scale * rng.normal(size=4) for a in env.agents})
    for a in env.possible_agents:
        assert np.max(np.abs(infos[a]["wheel_speeds"])) <= 1.9


@pytest.mark.parametrize(
    "actions, match",
    [
        ({"robot_0": np.zeros(4), "robot_1": np.zeros(4)}, r"missing action for \['robot_2'\]"),
        ({"robot_0": np.zeros(4), "robot_1": np.zeros(4), "robot_2": np.zeros(4), "robot_9": np.zeros(4)}, "unknown"),
        (
            {"robot_0": np.zeros(4), "robot_1": np.zeros(3), "robot_2": np.zeros(4)},
            r"actions\['robot_1'\]: expected shape",
        ),
        (
            {"robot_0": np.zeros(4), "robot_1": np.zeros(4), "robot_2": [0, np.nan, 0, 0]},
            r"actions\['robot_2'\]: expected finite",
        ),
        ({"robot_0": np.full(4, np.inf), "robot_1": np.zeros(4), "robot_2": np.zeros(4)}, r"actions\['robot_0'\]"),
        ([np.zeros(4)] * 3, "expected a dict"),
    ],
)
def test_bad_actions_raise_and_leave_the_state_alone(actions, match):
    env = parallel_env()
    env.reset(seed=0)
    before = env.state().copy()
    with pytest.raises(ValueError, match=match):
        env.step(actions)
    assert np.array_equal(env.state(), before)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"dt": 0.0}, "dt: expected a positive"),
        ({"dt": -0.1}, "dt"),
        ({"offsets": (0.1, 0.2)}, "offsets: expected 3 values"),
        ({"edges": ((0, 1, -0.4),)}, "not connected"),
        ({"edges": ((0, 1, -0.4), (1, 5, 0.1))}, "outside"),
        ({"edges": ((0, 1, -0.4), (1, 2, -0.4), (0, 2, 0.0))}, "inconsistent"),
        ({"offsets": (-0.4, 0.9, -0.4)}, "centre of curvature"),
        ({"n_robots": 0}, "n_robots"),
        ({"speed": float("nan")}, "speed"),
        ({"max_steps": 0}, "max_steps"),
        ({"path": "spiral"}, "path: expected one of"),
        ({"scenario": "nope"}, "scenario: expected one of"),
        ({"wheels": 3}, "unexpected keyword argument 'wheels'"),
        ({"render_mode": "ascii"}, "render_mode"),
        ({"state_weights": (1, 2)}, "state_weights: expected 5 values"),
    ],
)
def test_bad_configurations_fail_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        parallel_env(**kwargs)


def test_bad_reset_options():
    env = parallel_env()
    with pytest.raises(ValueError, match=r"options\['poses'\]"):
        env.reset(options={"poses": np.zeros((2, 3))})
    with pytest.warns(UserWarning, match="ignoring unknown key"):
        env.reset(options={"pose": np.zeros((3, 3))})


def _offset_points(env, s):
    """Each robot's reference point, eq. (1), at arc lengths ``s`` ``(N,)``."""
    ref = env.sim.path.evaluate(s)
    return offset_point(ref[:, 0], ref[:, 1], ref[:, 2], np.asarray(env.config.offsets))


@pytest.mark.parametrize("by", ["poses", "s"])
def test_a_reset_farther_than_the_start_error_is_refused_and_changes_nothing(by):
    env, twin = parallel_env(), parallel_env()
    env.reset(seed=4)
    twin.reset(seed=4)
    s = np.array([1.0, 0.6, 0.2])
    x, y = _offset_points(env, s)
    limit = env.config.start_error  # max_tracking_error, 1.5 m, by default
    # at the limit: accepted, and every observation inside the space, the position errors near its edge
    near = np.column_stack([x + 0.999 * limit, y, np.zeros(3)])
    obs, _ = env.reset(options={"poses": near, "s": s})
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    assert max(abs(o[X_E]) for o in obs.values()) > 0.9 * limit
    twin.reset(options={"poses": near, "s": s})
    # 3 m away: by the poses given (the virtual vehicles drawn), or by the s given (the poses drawn)
    state = env.sim.initial_state(np.random.default_rng(0))
    far = {"poses": state["poses"] + [0.0, 3.0, 0.0]} if by == "poses" else {"s": state["s"] + 3.0}
    for seed in (None, 9):
        with pytest.raises(
            ValueError, match=rf"options\['{by}'\]: robot \d starts [2-4]\.\d+ m .* expected at most .* 1.5 m"
        ):
            env.reset(seed=seed, options=far)
        assert _same_bits(env.reset(), twin.reset())  # the generator as if the call had not been made


def test_a_pool_batch_refusing_a_reset_keeps_its_generators_and_scenarios():
    from formation_env.core.model.reference_paths import Circle
    from formation_env.scenarios import make_config

    pool = [make_config(), make_config(path=Circle(1.5))]
    batch, twin = (FormationBatch(pool, 4, assignment="sample") for _ in range(2))
    for b in (batch, twin):
        b.reset(seeds=[1, 2, 3, 4])
    scenarios = batch.scenario.copy()
    poses = batch.sim.pose[0] + [0.0, 5.0, 0.0]  # 5 m from copy 0's references; the other scenario is elsewhere
    with pytest.raises(ValueError, match=r"options\['poses'\]: copy \d: robot \d starts"):
        batch.reset(seeds=[7, None, 8, None], options={"poses": poses})
    np.testing.assert_array_equal(batch.scenario, scenarios)
    batch.reset()
    twin.reset()
    np.testing.assert_array_equal(batch.scenario, twin.scenario)
    np.testing.assert_array_equal(batch.obs, twin.obs)


def test_a_step_from_or_to_rest_realises_no_turn_of_the_direction_of_motion():
    """u_2 of eq. (8) is the direction of motion's rate: a robot at rest has none to turn from or to."""
    env = parallel_env(input_weights=(0.0, 1.0, 0.0, 0.0), max_tracking_error=100.0)  # the cost of u_2 alone
    env.reset(seed=0)
    limit, geometry = env.config.wheel_speed_limit, env.sim.geometry

    def moving(u, v):  # every robot with body twist (u, v, 0), virtual vehicles stopped (no k_p l_dot term)
        wheels = geometry.wheels_from_twist(np.array([u, v, 0.0])) / limit
        return {a: np.append(wheels, -1.0) for a in env.agents}

    costs = [env.step(act)[4]["robot_0"]["reward/input"] for act in (moving(0.0, 0.3), moving(0.3, 0.0))]
    assert costs[0] == 0.0  # from rest, sideways (a quarter turn from the heading): no turn realised
    assert costs[1] == pytest.approx(env.config.dt * (0.5 * np.pi / env.config.dt) ** 2)  # then a quarter turn
    assert env.step(moving(0.0, 0.0))[4]["robot_0"]["reward/input"] == 0.0  # and stopping


def test_custom_paths_and_sizes():
    from formation_env.core.model.reference_paths import Waypoints

    square = Waypoints([[0, 0], [4, 0], [4, 4], [0, 4]], closed=True)
    env = parallel_env(path=square, n_robots=5)
    assert len(env.possible_agents) == 5 and env.config.offsets == (-0.4, 0.4, -0.4, 0.4, -0.4)
    obs, _ = env.reset(seed=0)
    obs, rewards, *_ = env.step({a: np.zeros(4) for a in env.agents})
    assert set(obs) == set(rewards) == {f"robot_{i}" for i in range(5)}
    masks = np.array([obs[f"robot_{i}"][env.layout.slot_field("mask")] for i in range(5)])
    np.testing.assert_array_equal(masks, [[1, 0], [1, 1], [1, 1], [1, 1], [1, 0]])  # the zig-zag chain's ends
    assert all(np.isfinite(o).all() and env.observation_space(a).contains(o) for a, o in obs.items())
    assert env.config.resolved_path.closed and 16.0 < env.config.resolved_path.length < 20.0  # through the corners


def test_rgb_render_without_a_display():
    env = parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: np.zeros(4) for a in env.agents})
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    assert frame.std() > 10  # something was drawn
    env.close()
    assert parallel_env().render() is None


def test_returned_arrays_are_not_overwritten_by_later_steps():
    env = parallel_env()
    obs, infos = env.reset(seed=0)
    keep_obs = {a: o.copy() for a, o in obs.items()}
    keep_pose = infos["robot_0"]["pose"].copy()
    for _ in range(3):
        env.step({a: np.full(4, 0.5) for a in env.agents})
    assert all(np.array_equal(obs[a], keep_obs[a]) for a in obs)
    assert np.array_equal(infos["robot_0"]["pose"], keep_pose)


def _same_bits(a, b):
    """Outputs equal bit for bit: the same containers, keys, types, dtypes and bytes."""
    if isinstance(a, dict):
        return type(a) is type(b) and list(a) == list(b) and all(_same_bits(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same_bits, a, b))
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    return type(a) is type(b) and np.array(a).tobytes() == np.array(b).tobytes()


def test_copied_and_unpickled_envs_step_on_as_the_original():
    import copy
    import pickle

    env = parallel_env()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    for _ in range(5):
        env.step(random_actions(env, rng))
    copies = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    for _ in range(60):  # through an episode end and a reset
        actions = random_actions(env, rng)
        ends = [e.step(actions) if e.agents else e.reset() for e in (env, *copies)]
        assert all(_same_bits(ends[0], other) for other in ends[1:])


@pytest.mark.parametrize("scenario", ["paper-triangle", "line-triangle", "figure8-column"])
def test_a_seeded_reset_equals_a_reset_to_the_same_state(scenario):
    """reset() starts the copy in compiled code; reset(options=...) sets a state from Python: the same numbers."""
    for seed in range(5):
        env, given = parallel_env(scenario=scenario), parallel_env(scenario=scenario)
        start = given.sim.initial_state(np.random.default_rng(seed))
        assert _same_bits(env.reset(seed=seed), given.reset(options=dict(start)))
        assert np.array_equal(env.state(), given.state())


def test_huge_finite_actions_are_clipped_without_warnings():
    env, clipped = parallel_env(), parallel_env()
    env.reset(seed=0)
    clipped.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = env.step({a: np.array([1e308, -1e308, 1e308, 1e308]) for a in env.agents})
    assert _same_bits(out, clipped.step({a: np.array([1.0, -1.0, 1.0, 1.0]) for a in env.agents}))


def test_metrics_at_a_reset_on_the_crossing_of_a_figure_eight():
    """The formation starts at s = 0, where the figure eight crosses itself: every robot is projected
    onto its own branch (a global search could pick the other one, half a lap away)."""
    for seed in range(5):
        env = parallel_env(path="figure8")
        _, infos = env.reset(seed=seed)
        assert max(i["formation_error"] for i in infos.values()) < 1.0, seed
        assert max(i["cross_track_error"] for i in infos.values()) < 1.0, seed


def test_compile_kernels_leaves_nothing_for_the_env_to_compile_in_a_timed_loop():
    """The experiment calls ``compile_kernels`` before its clock: an env's resets and steps add no signature."""
    from formation_env.core.kernels import step
    from formation_env.core.sim import compile_kernels

    compile_kernels()
    dispatchers = [step.run_copies, step.starts_from_draws]
    before = {d: len(d.signatures) for d in dispatchers}
    env = formation_env.parallel_env()
    env.reset(seed=0)
    for _ in range(3):
        env.step({a: np.zeros(4, dtype=np.float32) for a in env.agents})
    env.reset()
    assert {d: len(d.signatures) for d in dispatchers} == before
