"""Batched simulator of the formation task: arrays shaped ``(batch, n_robots, ...)``.

This is the whole environment minus the PettingZoo/Gymnasium plumbing: physics
(:mod:`formation_env.core.physics`: eq. (5)-(6), virtual vehicles, projection) and task
(:mod:`formation_env.core.task`: eq. (7)-(10), observation, metrics, termination), in the layouts
of :mod:`formation_env.core.layout`. The adapters in :mod:`formation_env.parallel` and
:mod:`formation_env.gym_env` only translate dicts and spaces.
"""

from __future__ import annotations

import weakref
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_env.core import threads
from formation_env.core._jit import kernel
from formation_env.core.claims import GEN, NEXT, claims_for, next_range
from formation_env.core.config import FormationConfig
from formation_env.core.episodes import AFTER_OUTS, EPISODES_END, OBS_OUT, START_END, Episodes, episode_copy
from formation_env.core.kinematics import WheelGeometry, reference_pose, wrap_angle
from formation_env.core.layout import N_METRIC, N_STATE, N_TERM, ObservationLayout
from formation_env.core.path_tables import PathTables
from formation_env.core.physics import Actuation, State, advance_copy
from formation_env.core.resident import Residents, arrays_at, enter, leave, wait_for_step
from formation_env.core.start import Start, draws, initial_states, restart_copy
from formation_env.core.task import Outputs, Task, observe, observe_copy

FloatArray = NDArray[np.float64]
StepOutput = Outputs  # what :meth:`FormationSim.step` and :meth:`FormationSim.reset` return


# The kernels' entry points take the named tuples unpacked: numba types a tuple argument field by
# field on every call from Python (microseconds), plain arrays and scalars in nanoseconds. These
# bounds cut the flat argument list back into the named tuples inside compiled code.
def flat_bounds(path_fields: int) -> tuple[int, int, int, int, int]:
    """Where the state, actuation, path tables (``path_fields`` of them), task and outputs end in the flat list."""
    state = len(State._fields)
    actuation = state + len(Actuation._fields)
    path = actuation + path_fields
    task = path + len(Task._fields)
    return state, actuation, path, task, task + len(Outputs._fields)


_STATE_END, _ACTUATION_END, _PATH_END, _TASK_END, _OUTPUTS_END = flat_bounds(len(PathTables._fields))


@kernel
def _unpack(args):
    return (
        State(*args[:_STATE_END]),
        Actuation(*args[_STATE_END:_ACTUATION_END]),
        PathTables(*args[_ACTUATION_END:_PATH_END]),
        Task(*args[_PATH_END:_TASK_END]),
        Outputs(*args[_TASK_END:_OUTPUTS_END]),
    )


@kernel
def _step_kernel(claims, actions, *args):
    """The copies claimed from ``claims`` of a step (:mod:`formation_env.core.claims`)."""
    state, act, path, task, out = _unpack(args)
    gen = claims[GEN]
    lo, hi = next_range(claims, gen, 0, 0)
    while lo < hi:
        for b in range(lo, hi):
            advance_copy(state, act, path, actions, b, act.dt)
            observe_copy(state, path, task, out, False, b)
        lo, hi = next_range(claims, gen, lo, hi)


@kernel
def _split_step_kernel(first, second, fractions, *args):
    """Copy ``b``: ``first`` for ``fractions[b] dt``, then ``second`` for the rest of the period (latency)."""
    state, act, path, task, out = _unpack(args)
    for b in range(state.pose.shape[0]):
        f = fractions[b]
        if f > 0.0:
            advance_copy(state, act, path, first, b, f * act.dt)
        advance_copy(state, act, path, second, b, (1.0 - f) * act.dt)
    observe(state, path, task, out, False)


@kernel
def _reset_some_kernel(claims, copies, *args):
    """The first outputs of the copies ``copies[k]``, ``k`` claimed from ``claims``; the others' outputs stay."""
    state, _, path, task, out = _unpack(args)
    gen = claims[GEN]
    lo, hi = next_range(claims, gen, 0, 0)
    while lo < hi:
        for k in range(lo, hi):
            observe_copy(state, path, task, out, True, copies[k])
        lo, hi = next_range(claims, gen, lo, hi)


@kernel
def _start_kernel(copies, u, lead, formation_s, s_noise, half_width, q, *args):
    """Copies ``copies[k]`` started from the draws ``u[k]`` (at rest), and their first outputs."""
    start = Start(lead, formation_s, s_noise, half_width, q)
    state, _, path, task, out = _unpack(args)
    for k in range(copies.shape[0]):
        restart_copy(start, path, u, k, state, copies[k])
        observe_copy(state, path, task, out, True, copies[k])


@kernel
def _episode_kernel(claims, actions, next_double, *args):
    """The copies claimed from ``claims`` of an episode step (:mod:`formation_env.core.episodes`)."""
    ep = Episodes(*args[:EPISODES_END])
    start = Start(*args[EPISODES_END:START_END])
    state, act, path, task, out = _unpack(args[START_END:])
    gen = claims[GEN]
    lo, hi = next_range(claims, gen, 0, 0)
    while lo < hi:
        for b in range(lo, hi):
            episode_copy(ep, next_double, start, state, act, path, task, out, actions, b)
        lo, hi = next_range(claims, gen, lo, hi)


@kernel
def _episode_resident(mailbox, claims, spins, seen, actions_like, next_double, *args):
    """A resident worker's share of episode steps after ``seen`` (:mod:`formation_env.core.resident`).

    ``args`` are :func:`_episode_kernel`'s; their ``obs_out`` and ``info_out``, and ``actions_like``,
    only give the shapes: each step's arrays are read from the mailbox.
    Returns the last step served once none comes (-1 when stopped).
    """
    start = Start(*args[EPISODES_END:START_END])
    state, act, path, task, out = _unpack(args[START_END:])
    shapes = Episodes(*args[:EPISODES_END])
    while True:
        step = wait_for_step(mailbox, seen, spins)
        if step < 0:
            return -1
        if step == seen:
            return seen
        seen = step
        actions, obs_out, info_out = arrays_at(mailbox, actions_like, shapes.obs_out, shapes.info_out)
        ep = Episodes(*(args[:OBS_OUT] + (obs_out, info_out) + args[AFTER_OUTS:EPISODES_END]))
        enter(mailbox)
        lo, hi = next_range(claims, step, 0, 0)
        while lo < hi:
            for b in range(lo, hi):
                episode_copy(ep, next_double, start, state, act, path, task, out, actions, b)
            lo, hi = next_range(claims, step, lo, hi)
        leave(mailbox)


class FormationSim:
    """The formation task over a batch of independent copies.

    Args:
        config: the episode definition.
        batch: number of independent copies simulated together.
    """

    def __init__(self, config: FormationConfig, batch: int = 1):
        self.config = config
        self.batch = batch
        self.path = config.resolved_path
        self.graph = config.graph
        self.geometry = WheelGeometry(config.wheel_alpha, config.wheel_base, config.wheel_speed_limit)
        n = config.n_robots
        self.n = n
        self.q = np.asarray(config.offsets)  # (N,)
        self.layout = ObservationLayout.of(config.preview, config.observation_degree)
        self.obs_dim = self.layout.dim
        # open paths: an episode ends once a virtual vehicle is within one step at s_dot_max of the end
        # (one more step would clamp it there); closed paths never end this way
        self.path_end = np.inf if self.path.closed else self.path.length - config.virtual_speed_limit * config.dt
        self._formation_positions = self.graph.formation_positions()  # s^c, leader at 0
        nbr_idx, nbr_mask, nbr_p = self.graph.neighbour_table(config.observation_degree)  # (N, D)
        self.task = Task(
            self.q,
            np.asarray(config.state_weights),
            np.asarray(config.input_weights),
            float(config.formation_weight),
            float(config.speed),
            float(config.dt),
            np.asarray(config.preview, dtype=np.float64),
            nbr_idx,
            nbr_mask,
            nbr_p,
            float(config.max_tracking_error),
        )
        self.actuation = Actuation(
            self.geometry.inverse * config.wheel_speed_limit,
            float(config.wheel_speed_limit),
            0.5 * config.virtual_speed_limit,
            float(config.dt),
        )
        z = np.zeros
        self.state_arrays = State(
            z((batch, n, 3)),
            z((batch, n, 3)),
            z((batch, n, 3)),
            z((batch, n)),
            z((batch, n)),
            z((batch, n)),
            z((batch, n)),
            z((batch, n)),
            np.tile(np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.0]), (batch, n, 1)),  # a unit tangent until a reset
        )
        sc = self._formation_positions
        self.start_constants = Start(
            float(config.start_s if self.path.closed else config.start_s - sc.min() + config.init_s_noise),
            np.asarray(sc, dtype=np.float64),
            float(config.init_s_noise),
            np.array([config.init_position_noise, config.init_position_noise, config.init_heading_noise]),
            np.asarray(self.q, dtype=np.float64),
        )
        self._args: tuple[Outputs | None, tuple] = (None, ())
        self._residents: Residents | None = None  # worker threads of the episode step (large batches)
        self._whole = claims_for(batch, batch)  # the claims of a step on the calling thread alone
        self._residents_finalizer: Any = None

    # views of the state, written in place by the kernels
    pose = property(lambda self: self.state_arrays.pose, doc="(B, N, 3) poses x, y [m], theta [rad]")
    twist = property(lambda self: self.state_arrays.twist, doc="(B, N, 3) body twists u, v [m/s], omega [rad/s]")
    wheels = property(lambda self: self.state_arrays.wheels, doc="(B, N, 3) wheel speeds [m/s]")
    s = property(lambda self: self.state_arrays.s, doc="(B, N) virtual vehicles' arc lengths [m]")
    s_dot = property(lambda self: self.state_arrays.s_dot, doc="(B, N) virtual vehicles' speeds [m/s]")
    s_proj = property(lambda self: self.state_arrays.s_proj, doc="(B, N) robots projected onto the path [m]")

    # ------------------------------------------------------------------ reset
    def initial_state(self, rng: np.random.Generator) -> dict[str, FloatArray]:
        """Seeded initial poses and virtual vehicles for one copy: near the formation at the start."""
        return self.initial_states([rng])[0]

    def initial_states(self, rngs: list[np.random.Generator], copies: Any = None) -> list[dict[str, FloatArray]]:
        """:meth:`initial_state` of several copies, copy ``k`` drawn from ``rngs[k]`` (one vectorised pass)."""
        poses, s = self.initial_arrays(rngs, copies)
        return [{"poses": poses[k], "s": s[k]} for k in range(len(rngs))]

    def initial_arrays(self, rngs: list[np.random.Generator], copies: Any = None) -> tuple[FloatArray, FloatArray]:
        """:meth:`initial_states` as arrays: poses ``(K, N, 3)`` and virtual vehicles ``s`` ``(K, N)``.

        Each generator draws exactly what it draws for a single copy (``4 N`` uniforms: the spread of
        the virtual vehicles, then of the poses; :mod:`formation_env.core.start`), and the compiled
        start turns them into states, as :meth:`start` does inside the batch. ``copies`` names the
        copies the states are for (every copy runs the same scenario here, so only a
        :class:`formation_env.core.mixed.MixedSim` reads it).
        """
        u = draws(rngs, self.n)
        s = np.empty((len(rngs), self.n))
        poses = np.empty((len(rngs), self.n, 3))
        initial_states(u, s, poses, *self._start_of(copies, len(rngs)), *self.path.tables)
        return poses, s

    def _start_of(self, copies: Any, k: int) -> Start:
        """The start constants of ``k`` copies ``copies`` (one scenario here: the config's)."""
        return self.start_constants

    def reset(self, states: list[dict[str, Any]], out: StepOutput | None = None, copies: Any = None) -> StepOutput:
        """Reset copies from ``states`` (keys ``poses`` (N, 3), ``s`` (N,), optional ``twists``).

        Args:
            states: one per copy reset.
            out: arrays to write into (from :meth:`new_output`) instead of fresh ones.
            copies: indices ``(K,)`` of the copies reset, ``states[k]`` for copy ``copies[k]``; the
                others keep their state and outputs. Default: every copy, in order.
        """
        k = self.batch if copies is None else np.asarray(copies).size
        if len(states) != k:
            raise ValueError(f"states: expected one per copy reset ({k}), got {len(states)}")
        twists = None
        if any("twists" in st for st in states):
            twists = np.array([np.broadcast_to(st.get("twists", 0.0), (self.n, 3)) for st in states])
        poses = np.array([st["poses"] for st in states]).reshape(k, self.n, 3)
        s = np.array([st["s"] for st in states]).reshape(k, self.n)
        return self.reset_arrays(poses, s, twists, out, copies)

    def reset_arrays(
        self,
        poses: FloatArray,
        s: FloatArray,
        twists: FloatArray | None = None,
        out: StepOutput | None = None,
        copies: Any = None,
    ) -> StepOutput:
        """:meth:`reset` from arrays: ``poses`` ``(K, N, 3)``, ``s`` ``(K, N)``, ``twists`` ``(K, N, 3)`` (None: at rest).

        Arrays that broadcast to those shapes (one state for every copy reset) are taken too.
        """
        idx = np.arange(self.batch) if copies is None else np.asarray(copies, dtype=np.int64).reshape(-1)
        sel = slice(None) if copies is None else idx
        self.pose[sel] = poses
        self.s[sel] = self._wrap(idx, np.broadcast_to(s, (len(idx), self.n)))
        self.twist[sel] = 0.0 if twists is None else twists
        self.wheels[sel] = self.geometry.wheels_from_twist(self.twist[sel])
        self.s_dot[sel] = 0.0
        out = self.new_output() if out is None else out
        if len(idx):
            self._reset_outputs(idx, out)
        return out

    def start(self, copies: Any, rngs: list[np.random.Generator], out: StepOutput) -> StepOutput:
        """Reset copies ``copies`` ``(K,)`` at rest from their seeded draws, ``rngs[k]`` for ``copies[k]``.

        The same states as ``reset_arrays(*initial_arrays(rngs, copies), copies=copies)``, in one
        compiled call.
        """
        idx = np.asarray(copies, dtype=np.int64).reshape(-1)
        if len(rngs) != len(idx):
            raise ValueError(f"rngs: expected one per copy reset ({len(idx)}), got {len(rngs)}")
        if len(idx):
            self._start(idx, draws(rngs, self.n), out)
        return out

    # ------------------------------------------------------------------ step
    def step(
        self,
        actions: FloatArray,
        out: StepOutput | None = None,
        first: FloatArray | None = None,
        fraction: float | FloatArray = 0.0,
    ) -> StepOutput:
        """Advance every copy by ``dt``.

        Args:
            actions: ``(B, N, 4)`` in ``[-1, 1]`` (clipped here): wheel speeds as fractions of
                the limit, then the virtual vehicle speed mapped onto ``[0, s_dot_max]``.
            out: arrays to write into (from :meth:`new_output`) instead of fresh ones.
            first, fraction: computation latency: in copy ``b``, ``first`` (like ``actions``) runs
                for ``fraction dt`` (a number in ``[0, 1)``, or one per copy, shaped ``(B,)``)
                before ``actions`` runs for the rest of the period.
        """
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        out = self.new_output() if out is None else out
        if first is not None:  # the fractions are only built here: the plain step is the hot path
            fractions = np.broadcast_to(np.asarray(fraction, dtype=np.float64), (self.batch,))
            if fractions.any():
                first = np.ascontiguousarray(first, dtype=np.float64)
                self._split_step(first, actions, np.ascontiguousarray(fractions), out)
                return out
        self._step(actions, out)
        return out

    # the kernel calls and scenario constants, overridden by formation_env.core.mixed.MixedSim
    def _wrap(self, copies: NDArray[np.int64], s: FloatArray) -> FloatArray:
        """Arc lengths ``s`` ``(K, N)`` of the copies ``copies`` onto their paths."""
        return self.path.wrap(s)

    def _reset_outputs(self, copies: NDArray[np.int64], out: Outputs) -> None:
        threads.run_on_ranges(_reset_some_kernel, len(copies), copies, *self._kernel_args(out))

    def step_episodes(self, actions: FloatArray, next_double: Any, episodes: Episodes, out: Outputs) -> None:
        """One vector step of every copy (:mod:`formation_env.core.episodes`): restart or step, then book-keep.

        ``next_double`` is numpy's ctypes ``next_double`` of PCG64, ``episodes.rng_state`` the copies'
        state addresses; the restarting copies draw their starts from them.
        """
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        self._step_episodes(actions, next_double, episodes, out)

    def _step_episodes(self, actions: FloatArray, next_double: Any, episodes: Episodes, out: Outputs) -> None:
        args = (next_double, *episodes, *self.start_constants, *self._kernel_args(out))
        self._run_episodes(_episode_kernel, _episode_resident, actions, args, episodes, out)

    def _run_episodes(
        self, kernel: Any, resident: Any, actions: FloatArray, args: tuple, episodes: Episodes, out: Outputs
    ) -> None:
        """``kernel(claims, actions, *args)`` over the batch: here alone, or with residents running ``resident``."""
        n = threads.threads_for(self.batch)
        if n == 1:
            self._whole[NEXT] = 0  # one claim of the whole batch
            kernel(self._whole, actions, *args)
            return
        # what the residents hold: everything but the step's actions, observation and info arrays
        key = (resident, args[0], *episodes[:OBS_OUT], *episodes[AFTER_OUTS:], out)
        if self._residents is None or not self._residents.matches(n - 1, key):
            if self._residents is not None:
                self._residents_finalizer()
            # templates of the step's arrays (the residents read each step's from the mailbox)
            templates = list(args)
            templates[1 + OBS_OUT] = np.empty_like(episodes.obs_out)
            templates[2 + OBS_OUT] = np.empty_like(episodes.info_out)
            crew_args = (np.empty_like(actions), *templates)
            self._residents = Residents(resident, n - 1, threads.CHUNK, self.batch, crew_args, key)
            # stopped with the sim (they hold its arrays, not the sim)
            self._residents_finalizer = weakref.finalize(self, self._residents.stop)
        self._residents.run(kernel, actions, episodes.obs_out, episodes.info_out, *args)

    def __getstate__(self) -> dict[str, Any]:  # a copy makes residents of its own
        state = self.__dict__.copy()
        state["_residents"] = state["_residents_finalizer"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    def _start(self, copies: NDArray[np.int64], u: FloatArray, out: Outputs) -> None:
        _start_kernel(copies, u, *self.start_constants, *self._kernel_args(out))

    def _step(self, actions: FloatArray, out: Outputs) -> None:
        if self.batch < 2 * threads.MIN_COPIES_PER_THREAD:  # the single env's path: no thread planning
            self._whole[NEXT] = 0  # one claim of the whole batch
            _step_kernel(self._whole, actions, *self._kernel_args(out))
        else:
            threads.run_on_ranges(_step_kernel, self.batch, actions, *self._kernel_args(out))

    def _split_step(self, first: FloatArray, actions: FloatArray, fractions: FloatArray, out: Outputs) -> None:
        _split_step_kernel(first, actions, fractions, *self._kernel_args(out))

    def _constants(self) -> tuple:
        return (*self.actuation, *self.path.tables, *self.task)

    def _kernel_args(self, out: Outputs) -> tuple:
        """The kernels' flat argument list (see ``_unpack``), kept while ``out`` stays the same."""
        if self._args[0] is not out:
            self._args = (out, (*self.state_arrays, *self._constants(), *out))
        return self._args[1]

    def new_output(self) -> StepOutput:
        """Fresh arrays for one step's outputs."""
        b, n = self.batch, self.n
        return Outputs(
            np.empty((b, n, self.obs_dim)),
            np.empty((b, n, N_TERM)),
            np.empty((b, n)),
            np.empty((b, n, N_METRIC)),
            np.empty(b, dtype=np.bool_),
        )

    def state(self) -> FloatArray:
        """Global state ``(B, N, N_STATE)`` in the order of :data:`formation_env.core.layout.STATE_FIELDS`."""
        out = np.concatenate([self.pose, self.twist, self.wheels, self.s[..., None], self.s_dot[..., None]], axis=-1)
        assert out.shape[-1] == N_STATE
        return out


def compile_kernels() -> None:
    """Compile (or load from numba's disk cache) the core's compiled functions, e.g. before a timed loop.

    The step and reset kernels, and the look-ups and inverses that controllers call on scalars and
    arrays (path evaluation and projection, eq. (1), the SE(2) logarithm, angle wrapping).
    """
    from formation_env.core.kinematics import offset_point, twist_between
    from formation_env.core.paths import Circle

    path = Circle(1.0)
    sim = FormationSim(FormationConfig(n_robots=1, path=path, offsets=(0.0,), edges=()))
    sim.reset([sim.initial_state(np.random.default_rng(0))])
    sim.start(np.zeros(1, dtype=np.int64), [np.random.default_rng(0)], sim.new_output())  # the env's reset
    sim.step(np.zeros((1, 1, 4)))
    path.evaluate(np.zeros(1))
    path.project(np.zeros((1, 2)))
    offset_point(0.0, 0.0, 0.0, 0.0)
    twist_between(0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.1)
    for copies in (1, 2):  # strided (copies, robots) views, as the env and a batch reset them
        reference_pose(np.zeros((copies, 3, 4)), np.zeros(3))
    wrap_angle(0.0)
    wrap_angle(np.zeros(2))
    wrap_angle(np.zeros((2, 3, 2))[..., 0])
