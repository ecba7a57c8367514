"""PettingZoo parallel environment: a thin adapter over :class:`formation_env.core.sim.FormationSim`."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from formation_env.core.kernels.physics import State
from formation_env.core.kernels.task import Outputs
from formation_env.core.model import validators
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.config_checks import check_reset_options
from formation_env.core.model.discrete_actions import N_ACTIONS, discrete_action_table
from formation_env.core.model.injected_faults import NOISE_TRUNCATION, FaultConfig, FaultModel
from formation_env.core.model.layout import METRIC_FIELDS, N_METRIC, N_TERM, STATE_FIELDS, TERM_FIELDS
from formation_env.core.sim import FormationSim
from formation_env.scenarios import make_config

__all__ = ["INFO_KEYS", "FormationParallelEnv", "parallel_env"]

ACTION_DIM = 4
REWARD_KEYS = tuple(f"reward/{name}" for name in (*TERM_FIELDS, "termination"))
INFO_KEYS = (*REWARD_KEYS, *METRIC_FIELDS, "wheel_speeds", "pose")  # every robot's info, every step and at reset


def _display(params: str, agents: list[str], item: Callable[[int, str], str], brackets: str = "{}") -> Any:
    """``lambda params: {item(0, agent 0), item(1, agent 1), ...}``: one display over the robots, compiled.

    ``item(i, name)`` is the source of robot ``i``'s entry, ``name`` its agent's name as a literal.
    Every step builds five dicts keyed by agent (and a list of the actions): a display with the
    names as constants costs half to two thirds of ``dict(zip(agents, values))``, ``dict.fromkeys``
    or a comprehension (no iterator, no call per robot). The source holds only the agents' names
    and the layout's.
    """
    items = ", ".join(item(i, repr(a)) for i, a in enumerate(agents))
    return eval(f"lambda {params}: {brackets[0]}{items}{brackets[1]}")


def _info_source(term: int, metric: int, w: str, p: str) -> str:
    """Source of one robot's info as a dict display (``INFO_KEYS``).

    Its reward terms are ``t[term]``, ``t[term + 1]``, ... and its metrics ``m[metric]``, ... (flat
    lists of floats), its wheel speeds and pose the arrays ``w`` and ``p``; ``penalty`` is the
    termination penalty of the step.
    """
    items = [f"{k!r}: t[{term + j}]" for j, k in enumerate(REWARD_KEYS[:N_TERM])]
    items += [f"{REWARD_KEYS[N_TERM]!r}: penalty"]
    items += [f"{k!r}: m[{metric + j}]" for j, k in enumerate(METRIC_FIELDS)]
    items += [f"'wheel_speeds': {w}", f"'pose': {p}"]
    return f"{{{', '.join(items)}}}"


# ``(terms, metrics, wheels, pose, penalty) -> {INFO_KEYS...}`` of one robot (baselines.vec_env builds its infos
# with it); names only from the layout
_info_dict = eval(f"lambda t, m, w, p, penalty: {_info_source(0, 0, 'w', 'p')}")


def _robot_info(i: int) -> str:
    """Robot ``i``'s info from every robot's terms ``t`` and metrics ``m`` (flat lists), wheels ``w``, poses ``p``."""
    return _info_source(N_TERM * i, N_METRIC * i, f"w[{i}]", f"p[{i}]")


class _Builders(NamedTuple):
    """The per-agent containers of a step, each one compiled display (:func:`_display`)."""

    actions: Any  # (actions dict) -> [each robot's action, in robot order]
    values: Any  # (list of N values) -> {agent: its value}
    same: Any  # (value) -> {agent: value}
    infos: Any  # (terms, metrics, wheels, pose, penalty) -> {agent: {INFO_KEYS...}}, terms and metrics flat

    @classmethod
    def of(cls, agents: list[str]) -> _Builders:
        return cls(
            _display("a", agents, lambda i, name: f"a[{name}]", "[]"),
            _display("v", agents, lambda i, name: f"{name}: v[{i}]"),
            _display("v", agents, lambda i, name: f"{name}: v"),
            _display("t, m, w, p, penalty", agents, lambda i, name: f"{name}: {_robot_info(i)}"),
        )


class _Copy0(NamedTuple):
    """Copy 0's part of the sim's output buffers and state: the single env's arrays, as views made once."""

    obs: np.ndarray  # (N, obs_dim)
    reward_terms: np.ndarray  # (N * N_TERM,): flat, robot after robot (one list, one index per entry)
    reward: np.ndarray  # (N,)
    metrics: np.ndarray  # (N * N_METRIC,): flat likewise
    wheels: np.ndarray  # (N, 3)
    pose: np.ndarray  # (N, 3)

    @classmethod
    def of(cls, out: Outputs, state: State) -> _Copy0:
        return cls(
            out.obs[0], _flat(out.reward_terms[0]), out.reward[0], _flat(out.metrics[0]), state.wheels[0], state.pose[0]
        )


def _flat(rows: np.ndarray) -> np.ndarray:
    """``rows`` as a 1-d view: the sim writes every step into the buffers, which a copy would not see."""
    flat = rows.reshape(-1)
    assert np.shares_memory(flat, rows), "the output buffers are contiguous"
    return flat


_FIRST_COPY = np.zeros(1, dtype=np.int64)  # the copies the single env resets: its one


class FormationParallelEnv(ParallelEnv):
    """Omnidirectional robots follow one path in a flexible formation (Kanjanawanishkul and Zell).

    Each robot ``i`` has a lateral offset ``q_i`` from the reference path and a *virtual vehicle*
    at arc length ``s_i`` that it follows; neighbours in the formation graph want
    ``s_j = s_i + p_ij``. In turns, outer robots must go faster and inner ones slower (eq. (2)).

    ## Action space
    ``Box(-1, 1, (4,), float32)`` per robot; out-of-range values are clipped, so the wheel limits
    always hold. NaN or inf, a wrong shape, and a missing or unknown agent raise a ``ValueError``
    naming the agent and leave the state untouched.

    | index | meaning | mapping |
    |---|---|---|
    | 0-2 | wheel speeds nu_1..nu_3 of eq. (6) | ``nu_k = a_k * wheel_speed_limit`` [m/s] |
    | 3 | virtual vehicle speed s_dot | ``(a_3 + 1) / 2 * s_dot_max``, ``s_dot_max = 2 u_o`` by default |

    With ``action_type="discrete"``: ``Discrete(153)`` per robot (for value-based MARL: QMIX, VDN,
    IQL). Action ``k = 9 m + 3 r + c`` (a Python or numpy integer, or a bool as Gymnasium's
    ``Discrete`` takes one; anything else, or one outside ``[0, 153)``, raises a ``ValueError``
    naming the agent) is stepped as the continuous action in row ``k`` of ``env.action_table``
    (``(153, 4)``, read-only), the command of this grid:

    | part | index | command |
    |---|---|---|
    | motion ``m`` (17) | 0 | stop: body velocity ``u = v = 0`` |
    | | ``1 + 8 j + d`` | move in body-frame direction ``45 d`` degrees (0 forward, 90 left, 180 back, 270 right) at ``(0.5, 1.5)[j] u_o`` |
    | turn ``r`` (3) | 0, 1, 2 | ``omega = (-1, 0, +1)[r] u_o / (2 L_w)`` (1 rad/s by default: a turn in place drives every wheel at ``u_o / 2``) |
    | virtual speed ``c`` (3) | 0, 1, 2 | ``s_dot = (0.5, 1, 1.5)[c] u_o``, at most ``s_dot_max`` |

    The body twist ``(u, v, omega)`` gives the wheel speeds through eq. (6), scaled down uniformly
    where one would pass ``wheel_speed_limit`` (never with the default wheels and speeds);
    ``formation_env.core.model.discrete_actions`` builds the table. With discrete actions the Gymnasium view's
    action is ``MultiDiscrete([153] * N)`` (``make_vec`` batches it to ``(num_envs, N)`` integers),
    the TorchRL env's a ``Categorical`` ``(num_envs, N)``, the SB3 ``SharedPolicyVecEnv``'s
    ``Discrete(153)`` per slot (for SB3's DQN); BenchMARL's task offers both kinds (the algorithm
    picks).

    ## Observation space
    ``Box(float32)`` per robot, of length ``9 + P + 5 D`` (P preview points, D the config's
    ``max_degree``, by default the graph's maximum degree; a robot's unused slots are zeros, mask
    included); ``env.observation_labels`` names every entry and ``env.layout`` holds their
    positions (defined once, read by every adapter; no code indexes ``obs[7]``). The bounds are finite and follow
    from the config (``e_max`` below: ``max(max_tracking_error, sqrt(2) init_position_noise)``
    plus one step of the fastest robot and virtual vehicle, since the episode ends as soon as a robot
    is farther than ``max_tracking_error`` from its reference pose; ``u_f_max``: the fastest forward
    speed the wheel limit allows through the inverse of eq. (6); ``k_min``, ``k_max``: the path's
    curvature range; a relative margin of 1e-6 on computed bounds). ``reset(options=...)`` refuses
    poses farther than ``max(max_tracking_error, sqrt(2) init_position_noise)`` from their reference
    points (their first step would end the episode). Sensing noise (``faults``) is truncated at 4
    standard deviations and widens the bounds it touches by as much (``x_e``, ``y_e`` by
    ``4 pose_noise``; ``formation_error``, ``rel_x``, ``rel_y`` by ``4 neighbour_noise``), so every
    observation lies in the box. Every entry's box also holds 0 (``u_r`` from 0, a path's curvature
    from or to 0): vector wrappers (TorchRL's over Gymnasium's vector envs) fill the entries of the
    copies that did not end with zeros, which must lie in the box.

    | index | name | meaning | bounds |
    |---|---|---|---|
    | 0-1 | x_e, y_e | position error in the Serret-Frenet frame of the offset path [m], eq. (7) | ``+-(e_max + 4 pose_noise)`` |
    | 2 | phi_e | direction-of-motion error [rad] | ``[-pi, pi]`` |
    | 3 | theta_e | heading error [rad] | ``[-pi, pi]`` |
    | 4 | eta | speed error u_f - u_r [m/s] | ``[-max u_r, u_f_max - min u_r]`` |
    | 5 | u_r | reference speed of eq. (2) [m/s] | ``u_o (1 - k q_i)`` over ``k_min..k_max`` and all ``q_i`` |
    | 6 | s_dot | own virtual-vehicle speed over the last step [m/s] | ``[0, s_dot_max]`` |
    | 7 | progress | s_i / path length (wraps on closed paths) | ``[0, 1]`` |
    | 8 | kappa | path curvature k_p(s_i) [1/m] | ``[k_min, k_max]`` |
    | 9..8+P | kappa_ahead | k_p(s_i + d) for each preview distance d [1/m] | ``[k_min, k_max]`` |
    | then, per neighbour slot | mask | 1 if the slot is used (the slot is all 0 when unused) | ``[0, 1]`` |
    | | formation_error | s_i - s_j + p_ij [m] | ``+-L/2`` on a closed path, ``+-(L + max abs(p_ij))`` on an open one, plus ``4 neighbour_noise`` |
    | | s_dot | the neighbour's s_dot [m/s] | ``[0, s_dot_max]`` |
    | | rel_x, rel_y | its position in this robot's body frame [m] | ``+-(diagonal of the path's bounding box + 2 max abs(q_i) + 2 e_max + 4 neighbour_noise)`` (virtual vehicles may drift apart, so not the spacings) |

    ## Reward
    ``-L_i * dt`` with ``L_i`` the stage cost of eq. (10): ``x_e' Q x_e + u_e' R u_e + W sum_j e_ij^2``,
    where ``u_e`` are the inputs of eq. (8) realised over the step, minus ``termination_penalty``
    on the step that terminates the episode (without it, a cost-only reward teaches RL agents to
    end episodes early: PPO's episodes were ~20 steps long after 1M steps). The parts are the ``reward/...`` entries of the info (each ``>= 0``; the
    reward is minus their sum).

    ## Info
    ``infos[agent]`` is flat, with the same keys, types and shapes at reset and every step (so that
    TorchRL, BenchMARL and RLlib can turn it into tensors); ``formation_env.parallel.INFO_KEYS``
    lists them. The metrics come from geometry only (robots projected onto the path), so that any
    two policies compare fairly.

    | key | value | meaning |
    |---|---|---|
    | ``reward/state``, ``reward/input``, ``reward/formation`` | float | the parts ``x_e' Q x_e dt``, ``u_e' R u_e dt``, ``W sum_j e_ij^2 dt`` of eq. (10) |
    | ``reward/termination`` | float | ``termination_penalty`` on the terminating step, else 0 |
    | ``formation_error`` | float | max over edges of ``abs(s_i - s_j + p_ij)`` on the projections [m] |
    | ``cross_track_error`` | float | ``abs(lateral distance - q_i)`` [m] |
    | ``heading_error`` | float | ``abs(theta - theta_p)`` at the projection [rad] |
    | ``speed_error`` | float | ``abs(u_f - u_r)`` [m/s] |
    | ``speed`` | float | forward speed ``u_f`` [m/s] |
    | ``wheel_speeds`` | ``(3,)`` float64 | ``nu_1..nu_3`` [m/s] |
    | ``pose`` | ``(3,)`` float64 | ``x, y`` [m], ``theta`` [rad] |

    ## Global state
    ``env.state()``: per robot ``formation_env.core.model.layout.STATE_FIELDS`` (pose, body twist, wheel
    speeds, virtual vehicle's ``s`` and ``s_dot``), flattened, in ``env.state_space``, a ``Box`` whose
    finite bounds follow from the config as the observation's (the path's extent, the wheel limit).

    ## Starting state
    Virtual vehicles in formation from ``start_s`` (the leader at ``start_s``) plus a uniform spread
    of ``init_s_noise``; robots at their reference poses plus uniform position and heading noise;
    all at rest. ``reset(options={"poses": (N, 3), "s": (N,)})`` sets them exactly. The same seed
    and actions give the same trajectory bit for bit.

    ## Faults
    Off by default and seeded by the episode: ``faults={"pose_noise": 0.01, "neighbour_delay": 2,
    "latency": 0.5, ...}`` (a dict or a ``FaultConfig``, whose fields document each with its unit
    and range) adds Gaussian sensing noise on the own pose errors (``pose_noise``,
    ``heading_noise``) and on the neighbour part of the observation (``neighbour_noise``), a delay
    of the neighbour part (``neighbour_delay`` steps), noise on the applied wheel speeds
    (``wheel_noise``), and computation latency from the observation to the action taking effect
    (``latency``, whole or fractional periods) with a jitter drawn each period (``latency_jitter``).
    The reward and the metrics stay those of the true state.

    ## Episode end
    Truncation after ``max_steps`` steps (``max_cycles`` is accepted as an alias) and, on an open
    path (``Line``, open ``Waypoints``), as soon as a virtual vehicle is within one step at
    ``s_dot_max`` of the path's end (past it the virtual vehicles would clamp and the formation
    collapse); termination of every robot as soon as one is farther than ``max_tracking_error``
    from its reference pose.

    ## Arguments
    Any field of :class:`formation_env.core.model.config.FormationConfig` as a keyword (``n_robots``, ``path``,
    ``offsets``, ``edges``, ``speed``, ``dt``, ``max_steps``, ...), ``scenario`` (a name in
    ``formation_env.SCENARIOS``, default ``"paper-triangle"``), ``render_mode``
    (``"rgb_array"`` or ``"human"``), or a ready ``config=``. An unknown keyword raises
    :class:`formation_env.scenarios.ConfigKeywordError` (both a ``TypeError`` and a ``ValueError``), naming it.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "name": "omni_formation_v1", "render_fps": 8}

    def __init__(
        self,
        scenario: str | None = None,
        render_mode: str | None = None,
        config: FormationConfig | None = None,
        max_cycles: int | None = None,
        **kwargs: Any,
    ):
        if max_cycles is not None:
            kwargs.setdefault("max_steps", max_cycles)
        if config is None:
            config = make_config(scenario, **kwargs)
        elif kwargs or scenario is not None:
            raise ValueError("config: pass either config= or scenario/keyword arguments, not both")
        elif not isinstance(config, FormationConfig):
            raise TypeError(
                f"config: expected a FormationConfig (formation_env.make_config(...)), got {type(config).__name__}"
                + (f"; a scenario's name goes in scenario={config!r}" if isinstance(config, str) else "")
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode: expected one of {self.metadata['render_modes']} or None, got {render_mode!r}"
            )
        self.config = config
        self.render_mode = render_mode
        self.sim = FormationSim(config, batch=1)
        # the sim writes each step into these; everything handed to the user is copied out of them
        self._buffers = self.sim.new_output()
        self.possible_agents = [f"robot_{i}" for i in range(config.n_robots)]
        self.agents: list[str] = []
        self._agent_set = frozenset(self.possible_agents)
        self.layout = self.sim.layout  # names and positions of the observation's entries
        self.observation_labels = self.layout.labels(config.preview)
        low, high = self._observation_bounds()
        obs_space = spaces.Box(low, high, dtype=np.float32)
        # action_type="discrete": action k steps as the continuous action action_table[k] (read-only, (153, 4))
        self.action_table = discrete_action_table(config) if config.action_type == "discrete" else None
        act_space: spaces.Space = (
            spaces.Box(-1.0, 1.0, (ACTION_DIM,), dtype=np.float32)
            if self.action_table is None
            else spaces.Discrete(N_ACTIONS)
        )
        self.observation_spaces = {a: obs_space for a in self.possible_agents}
        self.action_spaces = {a: act_space for a in self.possible_agents}
        self.state_space = spaces.Box(*self._state_bounds(), dtype=np.float32)
        self._rng: np.random.Generator | None = None
        faults = config.faults
        self._faults = (
            FaultModel(faults, self.layout, 1, config.n_robots, config.wheel_speed_limit)
            if faults is not None and faults.active
            else None
        )
        self._steps = 0
        self._renderer: Any = None
        self._max_steps = config.max_steps  # the episode's rules, read every step
        self._termination_penalty = float(config.termination_penalty)
        self._action_shape = (config.n_robots, ACTION_DIM)
        self._no_actions = np.zeros(self._action_shape)  # for the finiteness check
        self._derive()

    def _derive(self) -> None:
        """What every step reads, made from the rest of the env (again after a copy or unpickling).

        A copy could not keep them: ``copy.deepcopy`` and pickle turn a view into an array of its
        own, no longer the sim's, and pickle takes no compiled lambda.
        """
        self._copy0 = _Copy0.of(self._buffers, self.sim.state_arrays)
        self._build = _Builders.of(self.possible_agents)

    # ------------------------------------------------------------------ spaces
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box | spaces.Discrete:
        return self.action_spaces[agent]

    def _observation_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite ``(low, high)`` of every entry, float32 (the class docstring says where each comes from)."""
        cfg, path = self.config, self.sim.path
        q = np.asarray(cfg.offsets)
        k_lo, k_hi = path.min_curvature, path.max_curvature  # the tables' extremes; look-ups blend between rows
        scale = 1.0 - np.outer([k_lo, k_hi], q)  # eq. (4) dl/ds, linear in kappa: extremes at k_lo, k_hi
        u_r_lo, u_r_hi = cfg.speed * scale.min(), cfg.speed * scale.max()  # eq. (2)
        u_f_max = float(np.hypot(*self._twist_corners()[:, :2].T).max())  # |(u, v)| is convex in nu
        s_dot_max = cfg.virtual_speed_limit
        e_max = self._tracking_bound()
        faults = cfg.faults if cfg.faults is not None else FaultConfig()
        e_seen = e_max + NOISE_TRUNCATION * faults.pose_noise  # sensing noise is truncated (injected_faults.py)
        n_seen = NOISE_TRUNCATION * faults.neighbour_noise
        p_max = max((abs(p) for *_, p in cfg.edges), default=0.0)
        e_form = (0.5 * path.length if path.closed else path.length + p_max) + n_seen  # s in [0, L] if open
        # virtual vehicles drift apart freely, so the neighbour's offset is bounded by the path's extent (a box
        # around its points), both offsets and both tracking errors, not by the formation's spacings
        xy = path.tables.table[:, :2]
        rel = float(np.hypot(*(xy.max(axis=0) - xy.min(axis=0)))) + 2.0 * np.abs(q).max() + 2.0 * e_max + n_seen
        ranges = {
            "x_e": (-e_seen, e_seen),
            "y_e": (-e_seen, e_seen),
            "phi_e": (-np.pi, np.pi),
            "theta_e": (-np.pi, np.pi),
            "eta": (-u_r_hi, u_f_max - u_r_lo),
            "u_r": (u_r_lo, u_r_hi),
            "s_dot": (0.0, s_dot_max),
            "progress": (0.0, 1.0),
            "kappa": (k_lo, k_hi),
            "kappa_ahead": (k_lo, k_hi),
            "mask": (0.0, 1.0),
            "formation_error": (-e_form, e_form),
            "rel_x": (-rel, rel),
            "rel_y": (-rel, rel),
        }
        fields = [self.layout.field_of(k) for k in range(self.layout.dim)]
        low = np.array([ranges[f][0] for f in fields])
        high = np.array([ranges[f][1] for f in fields])
        # a margin for the kernels' rounding where a bound is computed, not exact (angles, 0, 1, s_dot_max)
        inexact = np.array([f not in ("phi_e", "theta_e", "progress", "mask", "s_dot") for f in fields])
        pad = np.where(inexact, 1e-6 * (1.0 + np.maximum(np.abs(low), np.abs(high))), 0.0)
        # every box holds 0: vector wrappers fill the entries of copies that did not end with zeros
        low, high = np.minimum(low - pad, 0.0), np.maximum(high + pad, 0.0)
        return low.astype(np.float32), high.astype(np.float32)

    def _twist_corners(self) -> np.ndarray:
        """The body twists ``(u, v, omega)`` at the 8 corners of the wheel-speed box (inverse of eq. (6))."""
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3))) * self.config.wheel_speed_limit
        return corners @ self.sim.geometry.inverse.T

    def _tracking_bound(self) -> float:
        """``e_max`` [m]: the farthest a robot gets from its reference point before its episode ends.

        A robot is within max_tracking_error of its reference pose, or the episode ends; a reset puts it
        within start_error (reset options included: FormationSim.check_start). The terminating step adds
        one step of its motion and of its reference's.
        """
        cfg, path = self.config, self.sim.path
        u_f_max = float(np.hypot(*self._twist_corners()[:, :2].T).max())
        k_max = max(abs(path.min_curvature), abs(path.max_curvature))
        q_max = float(np.abs(cfg.offsets).max())
        return cfg.start_error + cfg.dt * (u_f_max + cfg.virtual_speed_limit * (1.0 + q_max * k_max))

    def _state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Finite ``(low, high)`` of :meth:`state`, float32, from the config as the observation's.

        Per robot: ``x, y`` within the path's bounding box widened by the largest offset and the
        observation's ``e_max`` (a robot stays that close to its reference point, or the episode
        ends); ``theta`` in ``[-pi, pi]``; the body twist ``u, v, omega`` within what the wheel limit
        allows through the inverse of eq. (6) (linear in the wheel speeds: extreme at a corner of
        their box); the wheel speeds within the limit; ``s`` in ``[0, L]``; ``s_dot`` in
        ``[0, s_dot_max]``. Every bound contains 0, as the observation's do.
        """
        cfg, path = self.config, self.sim.path
        reach = float(np.abs(cfg.offsets).max()) + self._tracking_bound()
        xy = path.tables.table[:, :2]
        twist = np.abs(self._twist_corners()).max(axis=0)  # (u, v, omega): linear in nu
        (x_lo, y_lo), (x_hi, y_hi), nu = xy.min(axis=0) - reach, xy.max(axis=0) + reach, cfg.wheel_speed_limit
        ranges = {
            "x": (x_lo, x_hi),
            "y": (y_lo, y_hi),
            "theta": (-np.pi, np.pi),
            **{f: (-w, w) for f, w in zip(("u", "v", "omega"), twist)},
            **{f: (-nu, nu) for f in ("nu_1", "nu_2", "nu_3")},
            "s": (0.0, path.length),
            "s_dot": (0.0, cfg.virtual_speed_limit),
        }
        low = np.minimum([ranges[f][0] for f in STATE_FIELDS], 0.0)
        high = np.maximum([ranges[f][1] for f in STATE_FIELDS], 0.0)
        computed = np.isin(STATE_FIELDS, ("x", "y", "u", "v", "omega"))  # the rest are exact (wrapped or clipped)
        pad = np.where(computed, 1e-6 * (1.0 + np.maximum(np.abs(low), np.abs(high))), 0.0)  # the kernels' rounding
        n = cfg.n_robots
        return np.tile(low - pad, n).astype(np.float32), np.tile(high + pad, n).astype(np.float32)

    # ------------------------------------------------------------------ episode
    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        # both checked before the generator is touched: a rejected call changes nothing
        seed = validators.seed("seed", seed)
        given = check_reset_options(self.config, options, self.sim.geometry)
        rng = np.random.default_rng(seed) if seed is not None or self._rng is None else self._rng
        out = self._buffers
        if given:
            drawn = rng.bit_generator.state
            state = {**self.sim.initial_state(rng), **given}
            try:
                self.sim.check_start(state["poses"][None], state["s"][None], _FIRST_COPY, given)
            except ValueError:
                rng.bit_generator.state = drawn  # a rejected call changes nothing
                raise
            self.sim.reset([state], out=out)
        else:  # the same numbers as sim.reset of sim.initial_state, in one compiled call (~4 us against ~25 us)
            self.sim.start(_FIRST_COPY, [rng], out)
        self._rng = rng
        self.agents = list(self.possible_agents)
        self._steps = 0
        if self._faults is not None:  # a generator of the faults' own, drawn only when there are faults
            self._faults.reset(np.random.default_rng(self._rng.integers(2**63)), out.obs)
        obs = self._split_obs(self._copy0.obs if self._faults is None else self._faults.observe(out.obs)[0])
        infos = self._infos(0.0)
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode: call reset() first")
        stacked = (self._stack_actions(actions) if self.action_table is None else self._look_up(actions))[None]
        if self._faults is None:
            self.sim.step(stacked, out=self._buffers)
            obs = self._split_obs(self._copy0.obs)
        else:
            first, second, fraction = self._faults.actuate(stacked)
            out = self.sim.step(second, out=self._buffers, first=first, fraction=fraction)
            obs = self._split_obs(self._faults.observe(out.obs)[0])
        self._steps += 1
        build = self._build
        term = bool(self._buffers.terminated[0])
        trunc = self._steps >= self._max_steps or self._at_path_end()
        penalty = self._termination_penalty if term else 0.0
        reward = self._copy0.reward
        # x - 0.0 is x, bit for bit (-0.0 included): only a terminating step subtracts
        rewards = build.values((reward - penalty if term else reward).tolist())
        infos = self._infos(penalty)
        if term or trunc:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return obs, rewards, build.same(term), build.same(trunc), infos

    def _at_path_end(self) -> bool:
        """Open paths: a virtual vehicle is within one step at ``s_dot_max`` of the end (next, it would clamp)."""
        end = float(self.sim.path_end[0])
        return end != np.inf and float(self.sim.s[0].max()) >= end

    def _stack_actions(self, actions: dict[str, Any]) -> np.ndarray:
        """Validate the action dict (fast path first) and stack it to ``(N, 4)``."""
        if not isinstance(actions, dict) or actions.keys() != self._agent_set:
            raise self._agents_error(actions)
        try:
            raw = np.array(self._build.actions(actions))
        except (ValueError, TypeError):
            raw = None
        # booleans, integers and real floats only: a float64 conversion would take complex numbers,
        # strings, dates and records without a word
        if raw is None or raw.shape != self._action_shape or raw.dtype.kind not in "biuf":
            for a in self.possible_agents:
                shape = np.shape(actions[a])
                if shape != (ACTION_DIM,):
                    raise ValueError(f"actions[{a!r}]: expected shape ({ACTION_DIM},), got {shape}")
                validators.action_array(f"actions[{a!r}]", actions[a])
            raise ValueError("actions: expected numeric arrays of shape (4,)")
        stacked = raw.astype(np.float64)
        # x * 0 is 0 for a finite x and NaN for inf or NaN: one dot product checks them all (and cannot overflow)
        if not math.isfinite(np.vdot(stacked, self._no_actions)):
            bad = [a for a, row in zip(self.possible_agents, stacked) if not np.isfinite(row).all()]
            raise ValueError(f"actions[{bad[0]!r}]: expected finite values, got {np.asarray(actions[bad[0]]).tolist()}")
        return stacked

    def _look_up(self, actions: dict[str, Any]) -> np.ndarray:
        """``action_type="discrete"``: validate the dict of action indices and look them up, ``(N, 4)``."""
        if not isinstance(actions, dict) or actions.keys() != self._agent_set:
            raise self._agents_error(actions)
        keys = self._build.actions(actions)
        try:
            idx = np.array(keys)
        except (ValueError, TypeError):
            idx = None
        n = N_ACTIONS
        # the range on the list: for a few robots, Python's comparisons cost a fraction of numpy's min() and max()
        if (
            idx is None
            or idx.shape != (len(keys),)
            or idx.dtype.kind not in "iu"  # (bools below: an array of them would index as a mask)
            or not all(0 <= k < n for k in keys)
        ):
            for a in self.possible_agents:  # one by one: name the first bad one (numpy may have mixed them up)
                value = np.asarray(actions[a])
                if not (value.shape == () and value.dtype.kind in "biu" and 0 <= value < n):
                    raise ValueError(
                        f"actions[{a!r}]: expected an integer in [0, {n}) (action_type='discrete'), got {actions[a]!r}"
                    )
            idx = np.array([int(actions[a]) for a in self.possible_agents])  # each fine: e.g. int64 beside uint64
        return self.action_table[idx]

    def _agents_error(self, actions: Any) -> ValueError:
        """The error of an action dict that is no dict, or that misses or adds agents."""
        if not isinstance(actions, dict):
            return ValueError(f"actions: expected a dict keyed by agent, got {type(actions).__name__}")
        missing = sorted(self._agent_set - actions.keys())
        unknown = sorted(set(actions) - self._agent_set)
        parts = ([f"missing action for {missing}"] if missing else []) + (
            [f"unknown agent(s) {unknown}; expected {self.possible_agents}"] if unknown else []
        )
        return ValueError("actions: " + "; ".join(parts))

    def _split_obs(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """Each robot's row of a new float32 array (never the buffers the next step overwrites)."""
        return self._build.values(obs.astype(np.float32))

    def _infos(self, penalty: float) -> dict[str, dict[str, Any]]:
        """New dicts and arrays every call: a user may keep the infos of a step (see ``_Builders``)."""
        c = self._copy0
        return self._build.infos(c.reward_terms.tolist(), c.metrics.tolist(), c.wheels.copy(), c.pose.copy(), penalty)

    def state(self) -> np.ndarray:
        """Global state, flattened ``(N * N_STATE,)``: per robot ``formation_env.core.model.layout.STATE_FIELDS``."""
        return self.sim.state()[0].reshape(-1).astype(np.float32)

    # ------------------------------------------------------------------ rendering
    def render(self, mode: str | None = None) -> np.ndarray | None:
        """Draw the current frame in ``render_mode`` (``mode`` is ignored: RLlib passes one positionally)."""
        if self.render_mode is None:
            return None
        if self._renderer is None:
            from formation_env.render import Renderer

            self._renderer = Renderer(self.config, human=self.render_mode == "human")
        return self._renderer.draw(self.sim, self._steps)

    def __getstate__(self) -> dict[str, Any]:
        # a matplotlib figure loses its canvas when copied or pickled: copies rebuild their renderer;
        # the views and the info builder are made again from the copied state (see _derive)
        state = {**self.__dict__, "_renderer": None}
        del state["_copy0"], state["_build"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._derive()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(**kwargs: Any) -> FormationParallelEnv:
    """Make the PettingZoo parallel env; see :class:`FormationParallelEnv` for the arguments."""
    return FormationParallelEnv(**kwargs)
