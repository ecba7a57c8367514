"""Bad input is refused up front with a ValueError that names the field, and nothing is half-applied."""

import copy
import math
import pickle
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controllers import FeedbackPolicy
from controllers.nmpc import DistributedNMPC, Message, Network, Weights
from formation_env import FormationConfig, FormationGymEnv, make_config, parallel_env
from formation_env.core.model.reference_paths import PATHS, Circle, Ellipse, FigureEight, Line, Waypoints
from formation_env.scenarios import default_formation

ELLIPSE_LENGTH = PATHS["ellipse"]().length
FAST = settings(max_examples=150, deadline=2000)  # construction takes milliseconds: 2 s means a hang

# ---------------------------------------------------------------------- inputs a user found broken


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"wheel_alpha": math.nan}, "wheel_alpha"),
        ({"wheel_alpha": math.pi / 2}, "wheel_alpha"),
        ({"wheel_alpha": -math.pi / 2}, "wheel_alpha"),
        ({"wheel_alpha": -1.4, "wheel_base": 0.01}, "wheel_alpha, wheel_base: the wheel matrix"),
        ({"start_s": math.nan}, "start_s"),
        ({"start_s": -1.0}, "start_s"),
        ({"start_s": ELLIPSE_LENGTH + 0.1}, "start_s"),
        ({"path": "line", "start_s": 29.5}, "start_s: the formation"),
        ({"speed": True}, "speed"),
        ({"n_robots": True}, "n_robots"),
        ({"max_steps": 10.0}, "max_steps"),
        ({"speed": 1e300}, "speed"),
        ({"dt": 1e-300}, "dt"),
        ({"speed": 2.0, "dt": 1.0}, "speed, s_dot_max, dt"),
        ({"s_dot_max": 0.3}, "s_dot_max"),
        ({"state_weights": "12345"}, "state_weights"),
        ({"input_weights": {0: 1, 1: 1, 2: 1, 3: 1}}, "input_weights"),
        ({"preview": "123"}, "preview"),
        ({"preview": (0.3, True)}, r"preview\[1\]"),
        ({"offsets": (-0.4, "0.4", -0.4)}, r"offsets\[1\]"),
        ({"edges": ((0, 1.0, -0.4), (1, 2, -0.4))}, "edges"),
        ({"edges": ((0, 1.7, -0.4), (1, 2, -0.4))}, "edges"),
        ({"edges": ((True, 1, -0.4), (1, 2, -0.4))}, "edges"),
        ({"edges": "01"}, "edges"),
        ({"n_robots": 10**9}, "n_robots"),
        ({"n_robots": 4.0}, "n_robots"),
        ({"max_tracking_error": math.inf}, "max_tracking_error"),
    ],
)
def test_bad_config_values_name_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_config(**kwargs)


def test_numpy_scalars_are_numbers_and_are_stored_as_python_numbers():
    cfg = make_config(
        n_robots=np.int64(3),
        speed=np.float32(0.4),
        dt=np.float32(0.12),
        max_steps=np.int64(5),
        wheel_alpha=np.float32(0.5),
        offsets=np.array([-0.4, 0.4, -0.4], dtype=np.float32),
        edges=((np.int64(0), np.int32(1), np.float32(-0.4)), (1, 2, -0.4)),
        preview=[np.float32(0.3)],
    )
    assert type(cfg.n_robots) is int and type(cfg.max_steps) is int
    assert type(cfg.speed) is float and type(cfg.dt) is float and type(cfg.wheel_alpha) is float
    assert all(type(v) is float for v in cfg.offsets + cfg.preview)
    assert all(type(i) is int and type(j) is int and type(p) is float for i, j, p in cfg.edges)
    assert cfg.speed == pytest.approx(0.4) and cfg.edges[0] == (0, 1, pytest.approx(-0.4))
    env = parallel_env(config=cfg)
    obs, _ = env.reset(seed=np.int64(1))
    obs, rew, *_ = env.step({a: np.zeros(4) for a in env.agents})
    assert all(np.all(np.isfinite(o)) for o in obs.values()) and all(np.isfinite(r) for r in rew.values())


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Ellipse(1.5, 1.0, center=(math.nan, 0.0)), r"Ellipse: center\[0\]"),
        (lambda: Ellipse(1.5, 1.0, rotation=math.nan), "Ellipse: rotation"),
        (lambda: Ellipse(1.5, "1"), "Ellipse: semi-axes b"),
        (lambda: Ellipse(500.0, 400.0), "Ellipse: the path is"),
        (lambda: Circle(math.inf), "Circle: radius"),
        (lambda: Circle(1.0, center=(0.0, 0.0, 0.0)), "Circle: center: expected 2 values"),
        (lambda: Circle(True), "Circle: radius"),
        (lambda: Line(1e7), "Line: length"),
        (lambda: Line(5.0, start=(0.0, math.inf)), r"Line: start\[1\]"),
        (lambda: Line(5.0, heading=None), "Line: heading"),
        (lambda: FigureEight(rotation=math.inf), "FigureEight: rotation"),
        (lambda: FigureEight(a=math.nan), "FigureEight: a"),
        (lambda: Waypoints([[0, 0], [1, 0], [1, 1]], closed="False"), "Waypoints: closed"),
        (lambda: Waypoints([[0, 0], [1, 0], [1, 1]], closed=0), "Waypoints: closed"),
        (lambda: Waypoints("0011"), "Waypoints"),
        (lambda: Waypoints([["0", "0"], ["1", "1"]]), "Waypoints"),
        (lambda: Waypoints([[0, 0], [1e7, 0]]), "Waypoints"),
        (lambda: Waypoints([[0, 0], [1, 0], [math.nan, 1]]), "Waypoints"),
    ],
)
def test_bad_path_arguments_name_the_argument(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_paths_take_numpy_scalars():
    assert Circle(np.float32(1.5)).length == pytest.approx(2 * math.pi * 1.5, rel=1e-6)
    assert Line(np.int64(5)).length == pytest.approx(5.0)
    assert not Waypoints([[0, 0], [1, 0], [1, 1]], closed=np.bool_(False)).closed


# ---------------------------------------------------------------------- reset


def _first_obs(env, **kwargs):
    obs, _ = env.reset(**kwargs)
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize(
    "options, match",
    [
        ({"poses": np.zeros((2, 3))}, r"options\['poses'\]"),
        ({"poses": np.full((3, 3), np.nan)}, r"options\['poses'\]"),
        ({"poses": [["0"] * 3] * 3}, r"options\['poses'\]"),
        ({"poses": np.ones((3, 3), dtype=bool)}, r"options\['poses'\]"),
        ({"s": np.full(3, 1e300)}, r"options\['s'\]"),
        ({"s": "abc"}, r"options\['s'\]"),
        ({"twists": np.full((3, 3), 50.0)}, r"options\['twists'\]"),
        ([("poses", np.zeros((3, 3)))], "options: expected a dict"),
    ],
)
def test_a_rejected_reset_leaves_the_random_stream_alone(options, match):
    reference = parallel_env()
    _first_obs(reference, seed=0)
    expected = _first_obs(reference)  # the second episode after reset(seed=0)
    env = parallel_env()
    _first_obs(env, seed=0)
    with pytest.raises(ValueError, match=match):
        env.reset(options=options)
    np.testing.assert_array_equal(_first_obs(env), expected)


@pytest.mark.parametrize("seed", [-1, True, 1.5, "1", np.float64(2.0), [1]])
def test_bad_seeds_are_refused_and_change_nothing(seed):
    env = parallel_env()
    _first_obs(env, seed=0)
    expected = _first_obs(copy.deepcopy(env))
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=seed)
    np.testing.assert_array_equal(_first_obs(env), expected)
    with pytest.raises(ValueError, match="seed"):
        FormationGymEnv().reset(seed=seed)


def test_numpy_seeds_equal_python_seeds_in_both_views():
    np.testing.assert_array_equal(_first_obs(parallel_env(), seed=np.int64(7)), _first_obs(parallel_env(), seed=7))
    a, _ = FormationGymEnv().reset(seed=np.int64(7))
    b, _ = FormationGymEnv().reset(seed=7)
    np.testing.assert_array_equal(a, b)


def test_unknown_reset_keys_still_only_warn():
    env = parallel_env()
    with pytest.warns(UserWarning, match="ignoring unknown key"):
        env.reset(seed=0, options={"options": 1})
    assert env.agents == env.possible_agents


# ---------------------------------------------------------------------- open paths


def test_an_open_path_ends_the_episode_by_truncation_before_the_formation_collapses():
    env = parallel_env(path=Line(5.0), max_steps=1000)
    policy = FeedbackPolicy(env)
    obs, _ = env.reset(seed=0)
    steps, step = 0, env.config.virtual_speed_limit * env.config.dt
    while env.agents:
        s_before = env.sim.s[0].copy()
        obs, _, term, trunc, infos = env.step(policy.act(obs))
        steps += 1
    assert steps < 1000 and all(trunc.values()) and not any(term.values())
    length = env.sim.path.length
    assert env.sim.s[0].max() >= length - step and s_before.max() < length - step  # the first step that gets there
    assert env.sim.s[0].max() < length  # no virtual vehicle was clamped at the end
    assert max(i["formation_error"] for i in infos.values()) < 0.05  # still in formation


def test_a_closed_path_is_not_truncated_early():
    env = parallel_env(max_steps=40, speed=1.0, max_tracking_error=1e6)  # robots idle, vehicles at 2 m/s
    env.reset(seed=0)
    for k in range(40):
        *_, trunc, _ = env.step({a: np.array([0, 0, 0, 1.0]) for a in env.agents})
        assert all(trunc.values()) == (k == 39)


# ---------------------------------------------------------------------- rendering after copies


def test_copied_and_unpickled_envs_render_again():
    env = parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    for other in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        again = other.render()
        assert again.shape == frame.shape and again.dtype == np.uint8
        np.testing.assert_array_equal(again, frame)  # the same scene
        other.close()
    assert env.render().shape == frame.shape  # the original still renders
    env.close()


# ---------------------------------------------------------------------- NMPC options


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"Q": (-0.05, 0.05, 1e-4, 1e-4, 0.05)}, r"Q\[0\]"),
        ({"Q": (0.05, 0.05)}, "Q: expected 5 values"),
        ({"R": (math.nan, 1e-5, 1e-5, 5e-6)}, r"R\[0\]"),
        ({"R": (0.0, 1e-5, 1e-5, 5e-6)}, r"R\[0\]"),
        ({"P": "abcde"}, "P"),
        ({"K": "abcd"}, "K"),
        ({"K": (0.5, 0.5, 0.5, -0.5)}, r"K\[3\]"),
        ({"W": -1.0}, "W"),
        ({"W": True}, "W"),
        ({"kappa": 0.0}, "kappa"),
        ({"terminal_region_weight": math.nan}, "terminal_region_weight"),
    ],
)
def test_bad_nmpc_weights_name_the_weight(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Weights(**kwargs)


def test_nmpc_weights_take_numpy_values():
    w = Weights(Q=np.full(5, 0.05, dtype=np.float32), W=np.float32(0.05), kappa=np.int64(10))
    assert w.Q == pytest.approx((0.05,) * 5) and type(w.Q) is tuple and type(w.W) is float and w.kappa == 10.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"rk4_steps": 0}, "rk4_steps"),
        ({"max_iter": -1}, "max_iter"),
        ({"horizon": 3.0}, "horizon"),
        ({"horizon": True}, "horizon"),
        ({"workers": "2"}, "workers"),
        ({"solver": 3}, "solver"),
        ({"weights": {"W": 1.0}}, "weights"),
        ({"network": Network([[1], [0]])}, "network"),
        ({"network": "perfect"}, "network"),
    ],
)
def test_bad_nmpc_options_are_refused_before_building(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DistributedNMPC(parallel_env(), **kwargs)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"delay": -1}, "delay"),
        ({"delay": 1.5}, "delay"),
        ({"delay": True}, "delay"),
        ({"loss": math.nan}, "loss"),
        ({"loss": 1.0}, "loss"),
        ({"loss": "0.1"}, "loss"),
        ({"seed": -3}, "seed"),
        ({"seed": 2.0}, "seed"),
        ({"neighbours": [[1], [2]]}, r"neighbours\[1\]"),
        ({"neighbours": [[0], [0]]}, r"neighbours\[0\]"),
        ({"neighbours": "01"}, "neighbours"),
    ],
)
def test_bad_network_options_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Network(**{"neighbours": [[1], [0]], **kwargs})


def _drops(net, seed):
    """Which of 100 messages the network drops after ``reset(seed)``."""
    net.reset(seed)
    for k in range(100):
        net.send(Message(0, k, np.zeros(2)), now=k)
    return sorted(msg.start for *_, msg in net._in_flight)


def test_an_explicit_network_seed_wins_over_the_episode_seed():
    fixed = Network([[1], [0]], loss=0.5, seed=3)
    first, second = _drops(fixed, 0), _drops(fixed, 99)
    assert first == second == _drops(Network([[1], [0]], loss=0.5, seed=3), None)
    free = Network([[1], [0]], loss=0.5)
    assert _drops(free, 0) != _drops(free, 99)  # without one, the episode seed drives the losses
    assert _drops(free, 5) == _drops(Network([[1], [0]], loss=0.5), 5)
    with pytest.raises(ValueError, match="seed"):
        fixed.reset(-1)


def test_the_policy_reset_keeps_an_explicit_network_seed():
    env = parallel_env()
    net = Network([list(n) for n in env.config.graph.neighbours], loss=0.5, seed=11)
    policy = DistributedNMPC(env, network=net)
    policy.reset(seed=123)
    reference = np.random.default_rng(11).random(5)
    np.testing.assert_array_equal(policy.network._rng.random(5), reference)


# ---------------------------------------------------------------------- property tests

NAN_INF = st.sampled_from([math.nan, math.inf, -math.inf, np.float32("nan"), np.float64("inf")])
NOT_A_NUMBER = st.one_of(
    st.booleans(),
    st.text(max_size=4),
    st.none(),
    st.lists(st.floats(0, 1), max_size=3),
    st.complex_numbers(),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.just(np.bool_(True)),
    NAN_INF,
)


def outside(lo, hi, lo_open=False, hi_open=False):
    """Finite floats outside [lo, hi] (or outside an open end)."""
    parts = []
    if lo is not None:
        parts.append(st.floats(-1e300, lo, exclude_max=not lo_open))
    if hi is not None:
        parts.append(st.floats(hi, 1e300, exclude_min=not hi_open))
    return st.one_of(parts)


FLOAT_RANGES = {  # field: (lo, hi, lo_open, hi_open), the config's documented ranges
    "speed": (0.0, 10.0, True, False),
    "dt": (1e-6, 10.0, False, False),
    "s_dot_max": (0.4, 20.0, False, False),  # >= the default speed
    "wheel_alpha": (-1.4, 1.4, False, False),
    "wheel_base": (0.01, 10.0, False, False),
    "wheel_speed_limit": (0.0, 10.0, True, False),
    "formation_weight": (0.0, 1e6, False, False),
    "termination_penalty": (0.0, 1e6, False, False),
    "init_position_noise": (0.0, 100.0, False, False),
    "init_heading_noise": (0.0, math.pi, False, False),
    "init_s_noise": (0.0, 100.0, False, False),
    "max_tracking_error": (0.0, 1e6, True, False),
    "start_s": (0.0, ELLIPSE_LENGTH, False, True),
}
SEQUENCES = {
    "offsets": (3, -1000.0, 1000.0),
    "state_weights": (5, 0.0, 1e6),
    "input_weights": (4, 0.0, 1e6),
    "preview": (None, 0.0, 1000.0),
}


def bad_float(field):
    lo, hi, lo_open, hi_open = FLOAT_RANGES[field]
    wrong = NOT_A_NUMBER.filter(lambda v: v is not None) if field == "s_dot_max" else NOT_A_NUMBER
    return st.one_of(wrong, outside(lo, hi, lo_open, hi_open))


def bad_int(lo, hi):
    ints = (
        st.integers(max_value=lo - 1)
        if hi is None
        else st.one_of(st.integers(max_value=lo - 1), st.integers(min_value=hi + 1))
    )
    return st.one_of(NOT_A_NUMBER, st.floats(-10, 300), ints)


def bad_sequence(field):
    length, lo, hi = SEQUENCES[field]
    element = st.one_of(NOT_A_NUMBER, outside(lo, hi))
    good = st.floats(max(lo, -0.3), min(hi, 0.3))
    size = length or 3
    with_bad_item = st.tuples(st.lists(good, min_size=size - 1, max_size=size - 1), element, st.integers(0, size - 1))
    options = [
        st.text(max_size=6),
        st.dictionaries(st.integers(0, 5), st.floats(0, 1), max_size=5),
        st.integers(),
        st.frozensets(st.floats(0, 1), max_size=5),
        st.floats(),
        with_bad_item.map(lambda t: tuple(t[0][: t[2]] + [t[1]] + t[0][t[2] :])),
    ]
    if length is not None:
        options.append(st.lists(good, max_size=8).filter(lambda v: len(v) != length))
    else:
        options.append(st.lists(good, min_size=33, max_size=40))
    return st.one_of(options)


BAD_EDGE_ITEM = st.one_of(
    st.tuples(st.floats(0, 2), st.just(1), st.just(-0.4)),
    st.tuples(st.just(0), st.booleans(), st.just(-0.4)),
    st.tuples(st.just(0), st.integers(3, 10**6), st.just(-0.4)),
    st.tuples(st.just(0), st.just(1), NOT_A_NUMBER),
    st.tuples(st.just(0), st.just(1)),
    st.text(max_size=3),
)
BAD_EDGES = st.one_of(
    st.text(max_size=4),
    st.integers(),
    st.dictionaries(st.integers(), st.integers(), max_size=2),
    BAD_EDGE_ITEM.map(lambda e: (e, (1, 2, -0.4))),
)

INVALID = st.one_of(
    *[st.tuples(st.just(f), bad_float(f)) for f in FLOAT_RANGES],
    *[st.tuples(st.just(f), bad_sequence(f)) for f in SEQUENCES],
    st.tuples(st.just("n_robots"), bad_int(1, 256)),
    st.tuples(st.just("max_steps"), bad_int(1, None)),
    st.tuples(st.just("edges"), BAD_EDGES),
    st.tuples(
        st.just("path"),
        st.one_of(
            st.text(max_size=8).filter(lambda s: s not in PATHS),
            st.integers(),
            st.none(),
            st.lists(st.floats(), max_size=2),
        ),
    ),
)


@FAST
@given(INVALID)
def test_random_invalid_configs_always_raise_a_value_error_naming_the_field(case):
    field, value = case
    for build in (make_config, FormationConfig):
        with pytest.raises(ValueError) as err:
            build(**{field: value})
        assert field in str(err.value)


BAD_NUMBER = st.one_of(NOT_A_NUMBER, st.floats(-1e300, -1e-9))
BAD_POINT = st.one_of(
    st.text(max_size=3),
    st.tuples(NOT_A_NUMBER, st.just(0.0)),
    st.tuples(st.floats(1e6, 1e300, exclude_min=True), st.just(0.0)),
    st.lists(st.floats(0, 1), max_size=1),
)
BAD_PATHS = st.one_of(
    BAD_NUMBER.map(lambda v: lambda: Ellipse(v, 1.0)),
    NOT_A_NUMBER.map(lambda v: lambda: Ellipse(1.5, 1.0, rotation=v)),
    BAD_POINT.map(lambda v: lambda: Ellipse(1.5, 1.0, center=v)),
    st.one_of(BAD_NUMBER, st.floats(160.0, 1e300)).map(lambda v: lambda: Circle(v)),
    st.one_of(BAD_NUMBER, st.floats(1000.0, 1e300, exclude_min=True)).map(lambda v: lambda: Line(v)),
    BAD_POINT.map(lambda v: lambda: Line(5.0, start=v)),
    BAD_NUMBER.map(lambda v: lambda: FigureEight(b=v)),
    st.one_of(st.text(max_size=5), st.integers(), st.none()).map(
        lambda v: lambda: Waypoints([[0, 0], [1, 0], [1, 1]], closed=v)
    ),
    st.one_of(
        st.text(max_size=5),
        st.lists(st.lists(NOT_A_NUMBER, min_size=2, max_size=2), min_size=2, max_size=3),
        st.lists(st.floats(0, 1), min_size=2, max_size=4),
    ).map(lambda v: lambda: Waypoints(v)),
)


@FAST
@given(BAD_PATHS)
def test_random_invalid_paths_always_raise_a_value_error(make):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy RuntimeWarning on the way to the error either
        with pytest.raises(ValueError):
            make()


BAD_WEIGHTS = st.one_of(
    *[
        st.tuples(
            st.just(f),
            st.one_of(
                st.text(max_size=5),
                st.lists(st.floats(0, 1), max_size=7).filter(lambda v, n=n: len(v) != n),
                st.lists(BAD_NUMBER, min_size=n, max_size=n),
            ),
        )
        for f, n in (("Q", 5), ("R", 4), ("P", 5), ("K", 4))
    ],
    *[
        st.tuples(
            st.just(f),
            st.one_of(
                BAD_NUMBER.filter(lambda v, f=f: v is not None or f != "W"),  # W=None: the env's
                st.floats(1e6, 1e300, exclude_min=True),
            ),
        )
        for f in ("W", "kappa", "terminal_region_weight")
    ],
)


@FAST
@given(BAD_WEIGHTS)
def test_random_invalid_nmpc_weights_always_raise_a_value_error_naming_the_weight(case):
    field, value = case
    with pytest.raises(ValueError) as err:
        Weights(**{field: value})
    assert str(err.value).startswith(field)


def maybe_numpy(strategy, kind=np.float64):
    return strategy.flatmap(lambda v: st.sampled_from([v, kind(v)]))


@settings(max_examples=40, deadline=None)
@given(
    path=st.sampled_from(sorted(PATHS)),
    n=maybe_numpy(st.integers(1, 6), np.int64),
    speed=maybe_numpy(st.floats(0.05, 1.0), np.float32),
    dt=maybe_numpy(st.floats(0.02, 0.3)),
    s_dot_factor=st.one_of(st.none(), st.floats(1.0, 2.0)),
    wheel_alpha=maybe_numpy(st.floats(-1.0, 1.4), np.float32),
    wheel_base=st.floats(0.05, 1.0),
    wheel_speed_limit=st.floats(0.5, 10.0),
    weights=st.lists(st.floats(0.0, 10.0), min_size=10, max_size=10),
    preview=st.lists(st.floats(0.0, 5.0), max_size=5),
    offset=st.floats(0.0, 0.3),
    noise=st.floats(0.0, 0.3),
    start=st.floats(0.0, 1.0),
    seed=st.integers(0, 2**32),
)
def test_random_valid_configs_construct_and_step_finitely(
    path,
    n,
    speed,
    dt,
    s_dot_factor,
    wheel_alpha,
    wheel_base,
    wheel_speed_limit,
    weights,
    preview,
    offset,
    noise,
    start,
    seed,
):
    length = PATHS[path]().length
    cfg = make_config(
        path=path,
        n_robots=n,
        speed=speed,
        dt=dt,
        s_dot_max=None if s_dot_factor is None else s_dot_factor * speed,
        wheel_alpha=wheel_alpha,
        wheel_base=wheel_base,
        wheel_speed_limit=wheel_speed_limit,
        state_weights=tuple(weights[:5]),
        input_weights=np.array(weights[5:9]),
        formation_weight=weights[9],
        preview=preview,
        init_position_noise=noise,
        init_s_noise=noise,
        start_s=start * (0.5 * length),
        max_tracking_error=1e6,  # random actions: keep the episode running
        **default_formation(int(n), offset=offset),
    )
    assert type(cfg.speed) is float and type(cfg.n_robots) is int
    env = parallel_env(config=cfg)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        obs, rew, _, _, infos = env.step({a: rng.uniform(-1, 1, 4) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        assert all(np.isfinite(r) for r in rew.values())
        assert all(np.max(np.abs(i["wheel_speeds"])) <= wheel_speed_limit + 1e-9 for i in infos.values())


BAD_OPTIONS = st.one_of(
    st.fixed_dictionaries(
        {
            "poses": st.one_of(
                st.text(max_size=3),
                st.lists(st.floats(0, 1), max_size=4),
                st.just(np.full((3, 3), np.nan)),
                st.just(np.ones((3, 3), bool)),
                st.floats(1e6, 1e300, exclude_min=True).map(lambda v: np.full((3, 3), v)),
            )
        }
    ),
    st.fixed_dictionaries(
        {"s": st.one_of(st.text(max_size=3), st.lists(st.floats(0, 1), max_size=2), NAN_INF.map(lambda v: [0, 0, v]))}
    ),
    st.fixed_dictionaries({"twists": st.floats(10.0, 1e6).map(lambda v: np.full((3, 3), v))}),
    st.one_of(st.text(max_size=3), st.integers(), st.lists(st.integers(), max_size=2)),
)


@settings(max_examples=60, deadline=None)
@given(BAD_OPTIONS)
def test_random_invalid_reset_options_raise_and_leave_the_env_alone(options):
    env = parallel_env()
    _first_obs(env, seed=3)
    before = env.state().copy()
    expected = _first_obs(copy.deepcopy(env))
    with pytest.raises(ValueError, match="options"):
        env.reset(options=options)
    np.testing.assert_array_equal(env.state(), before)
    np.testing.assert_array_equal(_first_obs(env), expected)


ODD_DTYPES = {
    "complex": np.array([0.5 + 1j, 0, 0, 0]),
    "string": np.array(["0.5", "0", "0", "0"]),
    "datetime64": np.array([1, 2, 3, 4], dtype="datetime64[s]"),
    "timedelta64": np.array([1, 2, 3, 4], dtype="timedelta64[s]"),
    "structured": np.zeros(4, dtype=[("a", "f8")]),
}


@pytest.mark.parametrize("kind", sorted(ODD_DTYPES))
def test_actions_of_non_real_dtypes_are_refused_everywhere(kind):
    """np.asarray(x, float) takes all of these silently (complex loses its imaginary part, strings are parsed)."""
    import gymnasium

    from formation_env.batch import FormationBatch

    odd = ODD_DTYPES[kind]
    env = parallel_env()
    env.reset(seed=0)
    before = env.state().copy()
    actions = {a: np.zeros(4, dtype=np.float32) for a in env.agents}
    actions["robot_1"] = odd
    with pytest.raises(ValueError, match=r"actions\['robot_1'\]: expected real numbers, got an array of dtype"):
        env.step(actions)
    np.testing.assert_array_equal(env.state(), before)  # nothing stepped
    envs = gymnasium.make_vec("formation_env/OmniFormation-v1", num_envs=2, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    with pytest.raises(ValueError, match="actions: expected real numbers"):
        envs.step(np.stack([np.tile(odd, 3)] * 2))
    batch = FormationBatch(env.config, 2)
    batch.reset(seeds=[0, 1])
    with pytest.raises(ValueError, match="actions: expected real numbers"):
        batch.step(np.stack([np.stack([odd] * 3)] * 2))


def test_unclear_errors_name_the_argument():
    import gymnasium

    from formation_env.batch import FormationBatch

    with pytest.raises(ValueError, match=r"max_steps: expected an integer in \[1, 4611686018427387904\]"):
        parallel_env(max_steps=2**63)
    with pytest.raises(ValueError, match="scenario: expected one of"):
        parallel_env(scenario=["paper-triangle"])
    with pytest.raises(TypeError, match="config: expected a FormationConfig .*scenario='paper-triangle'"):
        parallel_env(config="paper-triangle")
    envs = gymnasium.make_vec("formation_env/OmniFormation-v1", num_envs=2, vectorization_mode="vector_entry_point")
    with pytest.raises(ValueError, match="seed: expected None, an int or a list of 2 seeds, got 1.5"):
        envs.reset(seed=1.5)
    cfg = make_config()
    for size in (0, -1, True, 2.0, 10**9):
        with pytest.raises(ValueError, match="batch: expected an integer in"):
            FormationBatch(cfg, size)
