"""Batched simulator of the formation task: arrays shaped ``(batch, n_robots, ...)``.

This is the whole environment minus the PettingZoo/Gymnasium plumbing, over the compiled kernels of
:mod:`formation_env.core.kernels`: physics (:mod:`~formation_env.core.kernels.physics`: eq. (5)-(6),
virtual vehicles, projection), error states (:mod:`~formation_env.core.kernels.error_state`:
eq. (7)-(9)), observation (:mod:`~formation_env.core.kernels.observation`), reward
(:mod:`~formation_env.core.kernels.reward`: eq. (10)), metrics (:mod:`~formation_env.core.kernels.metrics`)
and termination, in the layouts of :mod:`formation_env.core.model.layout`. The adapters in
:mod:`formation_env.parallel` and :mod:`formation_env.gym_env` only translate dicts and spaces.

A simulator runs one config or a pool of them (:mod:`formation_env.core.kernels.scenario_pool`; one
config is a pool of one). Every reset, step and episode step of every copy is one per-copy function,
:func:`formation_env.core.kernels.step.run_copy`, and one kernel runs it over the copies a call names,
on the threads of :mod:`formation_env.core.runtime.threads`: the first ``reset()`` compiles that kernel
once, and every later call, a vector env's included, reuses it.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_env.core.kernels.episodes import NEXT_DOUBLE, Episodes, idle_episodes
from formation_env.core.kernels.physics import Actuation, State
from formation_env.core.kernels.scenario_pool import ScenarioConstants, check_pool, stack_paths, stack_tuples
from formation_env.core.kernels.start import Start, draws
from formation_env.core.kernels.step import (
    EPISODE,
    NO_ACTIONS,
    OBSERVE,
    START,
    STEP,
    entry_point,
    starts_from_draws,
)
from formation_env.core.kernels.task import Outputs, Task
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.kinematics import WheelGeometry, offset_point, reference_pose, wrap_angle
from formation_env.core.model.layout import N_METRIC, N_STATE, N_TERM, ObservationLayout
from formation_env.core.runtime import threads
from formation_env.core.runtime.claims import END, NEXT, claims_for

FloatArray = NDArray[np.float64]
StepOutput = Outputs  # what :meth:`FormationSim.step` and :meth:`FormationSim.reset` return


class FormationSim:
    """The formation task over a batch of independent copies, of one config or of a pool of them.

    Args:
        config: the episode definition, or a pool of them (a sequence of configs of one team size,
            observation layout, ``dt``, faults and wheels, checked by
            :func:`formation_env.core.kernels.scenario_pool.check_pool`; its errors name the argument ``name``).
        batch: number of independent copies simulated together.
        scenario: with a pool, each copy's initial scenario (default ``b % len(pool)``); change it
            with :meth:`assign`, then reset the copies moved.

    ``config`` is the first config of the pool, ``path`` its path; ``path_end`` is per copy ``(B,)``.
    """

    def __init__(
        self,
        config: FormationConfig | Sequence[FormationConfig],
        batch: int = 1,
        scenario: Any = None,
        name: str = "config",
    ):
        self.configs = [config] if isinstance(config, FormationConfig) else check_pool(config, name)
        config = self.config = self.configs[0]
        self.batch = batch
        self.geometry = WheelGeometry(config.wheel_alpha, config.wheel_base, config.wheel_speed_limit)
        members = [ScenarioConstants(cfg, self.geometry) for cfg in self.configs]
        self.path = members[0].path
        self.graph = config.graph
        self.n = n = config.n_robots
        self.q = np.asarray(config.offsets)  # (N,) of the first config
        self.layout = ObservationLayout.of(config.preview, config.observation_degree)
        self.obs_dim = self.layout.dim
        self._formation_positions = members[0].formation_positions
        self._members = members
        self._paths = stack_paths([m.path.tables for m in members])
        self._tasks = stack_tuples(Task, [m.task for m in members])
        self._actuations = stack_tuples(Actuation, [m.actuation for m in members])
        self._starts = stack_tuples(Start, [m.start for m in members])
        self._pool_end = np.array([m.path_end for m in members])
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
        self.scenario = np.zeros(batch, dtype=np.int64)
        self._all = np.arange(batch, dtype=np.int64)
        self._no_latency = np.zeros(batch)
        self._no_draws = np.zeros((0, 4 * n))
        self._idle = idle_episodes(self.scenario, self._pool_end)  # what calls other than episode steps pass
        self._args: tuple = (None, None, None, ())
        self._entries: dict[bool, Any] = {}  # the kernel's entry points for out: without episodes, with
        self._one = claims_for(batch, batch)  # the claims of a call on the calling thread alone
        self._busy, self._busy_pid = threading.Lock(), os.getpid()  # held by the call inside the kernel
        self._closed = False  # closed: the lock is held for good
        self._action_shape = (batch, n, 4)
        self.assign(self._all, self._all % len(self.configs) if scenario is None else scenario)

    # views of the state, written in place by the kernels
    pose = property(lambda self: self.state_arrays.pose, doc="(B, N, 3) poses x, y [m], theta [rad]")
    twist = property(lambda self: self.state_arrays.twist, doc="(B, N, 3) body twists u, v [m/s], omega [rad/s]")
    wheels = property(lambda self: self.state_arrays.wheels, doc="(B, N, 3) wheel speeds [m/s]")
    s = property(lambda self: self.state_arrays.s, doc="(B, N) virtual vehicles' arc lengths [m]")
    s_dot = property(lambda self: self.state_arrays.s_dot, doc="(B, N) virtual vehicles' speeds [m/s]")
    s_proj = property(lambda self: self.state_arrays.s_proj, doc="(B, N) robots projected onto the path [m]")

    @property
    def pool_size(self) -> int:
        return len(self.configs)

    def assign(self, copies: Any, scenario: Any) -> None:
        """Move ``copies`` to the pool's scenarios ``scenario`` (reset them before stepping)."""
        idx = np.ascontiguousarray(copies, dtype=np.int64).reshape(-1)
        which = np.broadcast_to(np.asarray(scenario, dtype=np.int64), idx.shape)
        if which.size and (which.min() < 0 or which.max() >= self.pool_size):
            raise ValueError(f"scenario: expected indices in [0, {self.pool_size}), got {which.tolist()}")
        self.scenario[idx] = which
        self.path_end = self._pool_end[self.scenario]

    # ------------------------------------------------------------------ reset
    def initial_state(self, rng: np.random.Generator) -> dict[str, FloatArray]:
        """Seeded initial poses and virtual vehicles for copy 0: near the formation at the start."""
        return self.initial_states([rng])[0]

    def initial_states(self, rngs: list[np.random.Generator], copies: Any = None) -> list[dict[str, FloatArray]]:
        """:meth:`initial_state` of several copies, copy ``copies[k]`` drawn from ``rngs[k]`` (one compiled pass)."""
        poses, s = self.initial_arrays(rngs, copies)
        return [{"poses": poses[k], "s": s[k]} for k in range(len(rngs))]

    def initial_arrays(self, rngs: list[np.random.Generator], copies: Any = None) -> tuple[FloatArray, FloatArray]:
        """:meth:`initial_states` as arrays: poses ``(K, N, 3)`` and virtual vehicles ``s`` ``(K, N)``.

        Each generator draws exactly what it draws for a single copy (``4 N`` uniforms: the spread of
        the virtual vehicles, then of the poses; :mod:`formation_env.core.kernels.start`), and the compiled
        start turns them into states on each copy's scenario, as :meth:`start` does inside the batch.
        ``copies`` (default ``0 .. K-1``) names the copies the states are for (with a pool: whose
        scenarios they start).
        """
        k = len(rngs)
        if self.pool_size == 1:  # any number of states, for any copies
            rows = np.zeros(k, dtype=np.int64)
        else:
            rows = self.scenario[
                np.arange(k) if copies is None else np.ascontiguousarray(copies, dtype=np.int64).reshape(-1)
            ]
        u = draws(rngs, self.n)
        s = np.empty((k, self.n))
        poses = np.empty((k, self.n, 3))
        starts_from_draws(u, s, poses, rows, self._starts, self._paths)
        return poses, s

    def check_start(self, poses: FloatArray, s: FloatArray, copies: Any, given: dict[str, Any]) -> None:
        """Refuse reset states that put a robot farther than ``start_error`` from its reference point.

        Such a robot would end the episode at its first step, and its observation would leave the
        observation space, whose bounds assume a reset within ``start_error``. ``poses`` ``(K, N, 3)``
        and ``s`` ``(K, N)`` are the states of ``copies`` ``(K,)``, made from the reset options
        ``given``. Raises ``ValueError`` naming the options, the copy, the robot and the distance.
        """
        names = "/".join(f"options[{k!r}]" for k in ("poses", "s") if k in given) or "options"
        idx = np.ascontiguousarray(copies, dtype=np.int64).reshape(-1)
        rows = self.scenario[idx]
        for c in np.unique(rows).tolist():
            member, cfg = self._members[c], self.configs[c]
            sel = rows == c
            ref = member.path.evaluate(member.path.wrap(s[sel]))  # (k, N, 4)
            xr, yr = offset_point(ref[..., 0], ref[..., 1], ref[..., 2], np.asarray(cfg.offsets))  # eq. (1)
            far = np.hypot(poses[sel][..., 0] - xr, poses[sel][..., 1] - yr)
            if far.max() > cfg.start_error:
                k, i = np.unravel_index(int(far.argmax()), far.shape)
                copy = "" if self.batch == 1 else f"copy {int(idx[sel][k])}: "
                raise ValueError(
                    f"{names}: {copy}robot {i} starts {far[k, i]:.4g} m from its reference point, expected at most "
                    f"max(max_tracking_error, sqrt(2) init_position_noise) = {cfg.start_error:.4g} m (it would end the "
                    "episode at once; raise max_tracking_error to start farther)"
                )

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
        idx = self._all if copies is None else np.ascontiguousarray(copies, dtype=np.int64).reshape(-1)
        sel = slice(None) if copies is None else idx
        s = np.broadcast_to(s, (len(idx), self.n))
        self.pose[sel] = poses
        th = self.pose[sel, :, 2]
        self.pose[sel, :, 2] = np.where(np.abs(th) > np.pi, wrap_angle(th), th)  # in [-pi, pi], as steps leave them
        self.s[sel] = [self._members[c].path.wrap(row) for c, row in zip(self.scenario[idx].tolist(), s)]
        self.twist[sel] = 0.0 if twists is None else twists
        self.wheels[sel] = self.geometry.wheels_from_twist(self.twist[sel])
        self.s_dot[sel] = 0.0
        out = self.new_output() if out is None else out
        if len(idx):
            self._call(OBSERVE, idx, out)
        return out

    def start(self, copies: Any, rngs: list[np.random.Generator], out: StepOutput) -> StepOutput:
        """Reset copies ``copies`` ``(K,)`` at rest from their seeded draws, ``rngs[k]`` for ``copies[k]``.

        The same states as ``reset_arrays(*initial_arrays(rngs, copies), copies=copies)``, in one
        compiled call.
        """
        idx = np.ascontiguousarray(copies, dtype=np.int64).reshape(-1)
        if len(rngs) != len(idx):
            raise ValueError(f"rngs: expected one per copy reset ({len(idx)}), got {len(rngs)}")
        if len(idx):
            self._call(START, idx, out, u=draws(rngs, self.n))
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
        if first is None:  # the plain step is the hot path: nothing else is built
            self._call(STEP, self._all, out, actions)
            return out
        fractions = np.ascontiguousarray(np.broadcast_to(np.asarray(fraction, dtype=np.float64), (self.batch,)))
        self._call(STEP, self._all, out, actions, np.ascontiguousarray(first, dtype=np.float64), fractions)
        return out

    def step_episodes(self, actions: FloatArray, episodes: Episodes, out: Outputs) -> None:
        """One vector step of every copy (:mod:`formation_env.core.kernels.episodes`): restart or step, then book-keep.

        ``episodes.rng_state`` holds the addresses of the copies' PCG64 states; the restarting copies
        draw their starts from them.
        """
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        self._call(EPISODE, self._all, out, actions, episodes=episodes)

    def _call(
        self,
        mode: int,
        copies: NDArray[np.int64],
        out: Outputs,
        actions: FloatArray | None = None,
        first: FloatArray | None = None,
        fractions: FloatArray | None = None,
        u: FloatArray | None = None,
        episodes: Episodes | None = None,
    ) -> None:
        """The kernel over ``copies``, on the threads :func:`formation_env.core.runtime.threads.threads_for` gives.

        One call at a time: a second thread calling while one is inside gets a ``RuntimeError`` (two
        kernels writing one batch's arrays at once corrupt its state and can crash the interpreter).
        """
        if not self._busy.acquire(blocking=False):
            if self._closed:
                raise RuntimeError("FormationSim: called after close()")
            if self._busy_pid == os.getpid():
                raise RuntimeError(
                    "FormationSim: called from two threads at once (one batch steps one call at a time: give "
                    "each thread an env or a batch of its own, or hold a lock around the calls)"
                )
            self._busy, self._busy_pid = threading.Lock(), os.getpid()  # forked while another thread was inside
            self._busy.acquire()
        try:
            self._call_kernel(mode, copies, out, actions, first, fractions, u, episodes)
        finally:
            self._busy.release()

    def _call_kernel(self, mode, copies, out, actions, first, fractions, u, episodes) -> None:
        if actions is None:
            actions = NO_ACTIONS
        elif actions.shape != self._action_shape:
            raise ValueError(f"actions: expected shape {self._action_shape}, got {actions.shape}")
        if first is None:
            first = actions
        elif first.shape != self._action_shape:
            raise ValueError(f"first: expected shape {self._action_shape}, got {first.shape}")
        run, tuples = self._kernel_args(out, episodes)
        fractions = self._no_latency if fractions is None else fractions
        u = self._no_draws if u is None else u
        if len(copies) < 2 * threads.MIN_COPIES_PER_THREAD:  # the single env's path: no thread planning
            self._one[NEXT] = 0  # one claim of every copy
            self._one[END] = len(copies)
            run(self._one, mode, copies, actions, first, fractions, u, NEXT_DOUBLE, *tuples)
        else:
            threads.run_on_ranges(run, len(copies), mode, copies, actions, first, fractions, u, NEXT_DOUBLE, *tuples)

    def _kernel_args(self, out: Outputs, episodes: Episodes | None) -> tuple[Any, tuple]:
        """The kernel's entry point and its named tuples: episodes, the pool's constants, state and outputs.

        Kept while ``out`` and ``episodes`` stay the same (a single env's step passes the same ones
        every time). The entry point is the compiled function of the argument types these give:
        calling it skips numba's dispatch, which types every argument anew on every call (about
        10 us for these tuples of ~80 arrays, half a single env's step). The per-call arguments are
        this class's own arrays or checked by :meth:`_call`, and episodes are
        :class:`formation_env.batch.FormationBatch`'s (whose ``obs_out`` and ``info_out``, the only
        arrays that change between its calls, it checks), so their types are those the entry point
        was found for.
        """
        if self._args[0] is not out or self._args[1] is not episodes:
            ep = self._idle if episodes is None else episodes
            tuples = (ep, self._starts, self.state_arrays, self._actuations, self._paths, self._tasks, out)
            if self._args[0] is not out:
                self._entries = {}
            key = episodes is None
            if key not in self._entries:
                self._entries[key] = entry_point(tuples)
            self._args = (out, episodes, self._entries[key], tuples)
        return self._args[2], self._args[3]

    def __getstate__(self) -> dict[str, Any]:  # a copy finds its entry points anew (compiled functions do not pickle)
        state = self.__dict__.copy()
        state["_args"], state["_entries"] = (None, None, None, ()), {}
        del state["_busy"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._busy, self._busy_pid = threading.Lock(), os.getpid()
        if self._closed:
            self._busy.acquire()

    def close(self) -> None:
        """Refuse every later reset and step (``RuntimeError``), once a call under way has returned."""
        if not self._closed:
            self._busy.acquire()  # waits for a call inside the kernel (the threads' pool is shared, not the sim's)
            self._closed = True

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
        """Global state ``(B, N, N_STATE)`` in the order of :data:`formation_env.core.model.layout.STATE_FIELDS`."""
        out = np.concatenate([self.pose, self.twist, self.wheels, self.s[..., None], self.s_dot[..., None]], axis=-1)
        assert out.shape[-1] == N_STATE
        return out


def compile_kernels() -> None:
    """Compile (or load from numba's disk cache) the core's compiled functions, e.g. before a timed loop.

    The kernel of every reset and step, the start draws, and the look-ups and inverses that
    controllers call on scalars and arrays (path evaluation and projection, eq. (1), the SE(2)
    logarithm, angle wrapping).
    """
    from formation_env.core.model.kinematics import offset_point, twist_between
    from formation_env.core.model.reference_paths import Circle

    path = Circle(1.0)
    sim = FormationSim(FormationConfig(n_robots=1, path=path, offsets=(0.0,), edges=()))
    sim.reset([sim.initial_state(np.random.default_rng(0))])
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


__all__ = ["FormationSim", "StepOutput", "compile_kernels"]
