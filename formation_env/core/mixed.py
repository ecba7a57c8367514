"""A batch whose copies follow different scenarios of one team size: the pool of a training family.

:class:`MixedSim` is a :class:`formation_env.core.sim.FormationSim` over a *pool* of configs (the
same team size, observation layout, ``dt``, faults and wheels; any path, offsets, graph, spacings and
speed): copy ``b`` runs scenario ``scenario[b]``, and a copy can move to another scenario of the
pool at a reset. The scenarios' constants are stacked along a leading pool axis (path tables
padded to the longest, the task and actuation per scenario); the step kernel picks copy ``b``'s
slices and runs the very per-copy physics and task of the single-scenario kernels, so copy ``b``
steps exactly as a single-scenario simulator of ``scenario[b]``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from formation_env.core import threads
from formation_env.core._jit import inline, kernel
from formation_env.core.claims import GEN, next_range
from formation_env.core.config import FormationConfig
from formation_env.core.episodes import AFTER_OUTS, EPISODES_END, OBS_OUT, START_END, Episodes, episode_copy
from formation_env.core.path_tables import PathTables
from formation_env.core.physics import Actuation, State, advance_copy
from formation_env.core.resident import arrays_at, enter, leave, wait_for_step
from formation_env.core.sim import FormationSim, flat_bounds
from formation_env.core.start import Start, restart_copy
from formation_env.core.task import Outputs, Task, observe_copy

__all__ = ["MixedSim", "check_pool"]


class PathStack(NamedTuple):
    """:class:`PathTables` of ``P`` paths, padded along the table and search axes."""

    table: np.ndarray  # (P, n_max + 1, 4)
    delta: np.ndarray  # (P, n_max, 4)
    h: np.ndarray  # (P,)
    n: np.ndarray  # (P,) int64
    length: np.ndarray  # (P,)
    closed: np.ndarray  # (P,) bool
    search_idx: np.ndarray  # (P, m_max) int64
    search_count: np.ndarray  # (P,) int64: the used part of search_idx, search_xy and search_cs
    search_xy: np.ndarray  # (P, 2, m_max)
    search_cs: np.ndarray  # (P, 2, m_max)
    block_count: np.ndarray  # (P,) int64: the used part of block_xy and block_r
    block_xy: np.ndarray  # (P, 2, k_max)
    block_r: np.ndarray  # (P, k_max)
    tangent: np.ndarray  # (P, n_max + 1, 2)
    tangent_delta: np.ndarray  # (P, n_max, 2)


def _stack(arrays: list[np.ndarray], dtype: Any = np.float64) -> np.ndarray:
    """``arrays`` (same rank) stacked on a new first axis, each zero-padded to the largest shape."""
    shape = tuple(max(a.shape[k] for a in arrays) for k in range(arrays[0].ndim))
    out = np.zeros((len(arrays), *shape), dtype=dtype)
    for p, a in enumerate(arrays):
        out[(p, *(slice(0, m) for m in a.shape))] = a
    return out


def stack_paths(tables: Sequence[PathTables]) -> PathStack:
    return PathStack(
        _stack([t.table for t in tables]),
        _stack([t.delta for t in tables]),
        np.array([t.h for t in tables], dtype=np.float64),
        np.array([t.n for t in tables], dtype=np.int64),
        np.array([t.length for t in tables], dtype=np.float64),
        np.array([t.closed for t in tables], dtype=np.bool_),
        _stack([np.asarray(t.search_idx, dtype=np.int64) for t in tables], np.int64),
        np.array([len(t.search_idx) for t in tables], dtype=np.int64),
        _stack([t.search_xy for t in tables]),
        _stack([t.search_cs for t in tables]),
        np.array([len(t.block_r) for t in tables], dtype=np.int64),
        _stack([t.block_xy for t in tables]),
        _stack([t.block_r for t in tables]),
        _stack([t.tangent for t in tables]),
        _stack([t.tangent_delta for t in tables]),
    )


def stack_tuples(kind: type, items: Sequence[NamedTuple]) -> NamedTuple:
    """Named tuples of one ``kind`` stacked field by field: scalars to ``(P,)``, arrays to ``(P, ...)``."""
    fields = []
    for name in kind._fields:
        values = [np.asarray(getattr(t, name)) for t in items]
        fields.append(_stack(values, values[0].dtype) if values[0].ndim else np.array(values))
    return kind(*fields)


@inline
def path_of(p: PathStack, c: int) -> PathTables:
    m, k = p.search_count[c], p.block_count[c]
    return PathTables(
        p.table[c],
        p.delta[c],
        p.h[c],
        p.n[c],
        p.length[c],
        p.closed[c],
        p.search_idx[c, :m],
        p.search_xy[c, :, :m],
        p.search_cs[c, :, :m],
        p.block_xy[c, :, :k],
        p.block_r[c, :k],
        p.tangent[c],
        p.tangent_delta[c],
    )


@inline
def task_of(t: Task, c: int) -> Task:
    return Task(
        t.q[c],
        t.state_w[c],
        t.input_w[c],
        t.formation_w[c],
        t.speed[c],
        t.dt[c],
        t.lookahead[c],
        t.nbr_idx[c],
        t.nbr_mask[c],
        t.nbr_p[c],
        t.max_error[c],
    )


@inline
def actuation_of(a: Actuation, c: int) -> Actuation:
    return Actuation(a.twist_per_action[c], a.wheel_limit[c], a.s_dot_scale[c], a.dt[c])


@inline
def start_of(s: Start, c: int) -> Start:
    return Start(s.lead[c], s.formation_s[c], s.s_noise[c], s.half_width[c], s.q[c])


# the flat argument list of formation_env.core.sim, with the stacked tables in the path's place
_STATE_END, _ACTUATION_END, _PATH_END, _TASK_END, _OUTPUTS_END = flat_bounds(len(PathStack._fields))


@kernel
def _unpack(args):
    return (
        State(*args[:_STATE_END]),
        Actuation(*args[_STATE_END:_ACTUATION_END]),
        PathStack(*args[_ACTUATION_END:_PATH_END]),
        Task(*args[_PATH_END:_TASK_END]),
        Outputs(*args[_TASK_END:_OUTPUTS_END]),
    )


@kernel
def _mixed_step_kernel(claims, actions, scenario, *args):
    """The copies claimed from ``claims`` of a step (:mod:`formation_env.core.claims`)."""
    state, acts, paths, tasks, out = _unpack(args)
    gen = claims[GEN]
    lo, hi = next_range(claims, gen, 0, 0)
    while lo < hi:
        for b in range(lo, hi):
            c = scenario[b]
            act = actuation_of(acts, c)
            path = path_of(paths, c)
            advance_copy(state, act, path, actions, b, act.dt)
            observe_copy(state, path, task_of(tasks, c), out, False, b)
        lo, hi = next_range(claims, gen, lo, hi)


@kernel
def _mixed_split_step_kernel(first, second, fractions, scenario, *args):
    state, acts, paths, tasks, out = _unpack(args)
    for b in range(state.pose.shape[0]):
        c = scenario[b]
        act = actuation_of(acts, c)
        path = path_of(paths, c)
        f = fractions[b]
        if f > 0.0:
            advance_copy(state, act, path, first, b, f * act.dt)
        advance_copy(state, act, path, second, b, (1.0 - f) * act.dt)
        observe_copy(state, path, task_of(tasks, c), out, False, b)


@kernel
def _mixed_reset_kernel(claims, copies, scenario, *args):
    state, _, paths, tasks, out = _unpack(args)
    gen = claims[GEN]
    lo, hi = next_range(claims, gen, 0, 0)
    while lo < hi:
        for k in range(lo, hi):
            b = copies[k]
            c = scenario[b]
            observe_copy(state, path_of(paths, c), task_of(tasks, c), out, True, b)
        lo, hi = next_range(claims, gen, lo, hi)


@kernel
def _mixed_start_kernel(copies, u, scenario, lead, formation_s, s_noise, half_width, q, *args):
    starts = Start(lead, formation_s, s_noise, half_width, q)
    state, _, paths, tasks, out = _unpack(args)
    for k in range(copies.shape[0]):
        b = copies[k]
        c = scenario[b]
        path = path_of(paths, c)
        restart_copy(start_of(starts, c), path, u, k, state, b)
        observe_copy(state, path, task_of(tasks, c), out, True, b)


@kernel
def _mixed_episode_kernel(claims, actions, next_double, *args):
    """:func:`formation_env.core.sim._episode_kernel` with copy ``b`` on its scenario ``episodes.scenario[b]``."""
    ep = Episodes(*args[:EPISODES_END])
    starts = Start(*args[EPISODES_END:START_END])
    state, acts, paths, tasks, out = _unpack(args[START_END:])
    gen = claims[GEN]
    lo, hi = next_range(claims, gen, 0, 0)
    while lo < hi:
        for b in range(lo, hi):
            c = ep.scenario[b]
            path = path_of(paths, c)
            episode_copy(
                ep,
                next_double,
                start_of(starts, c),
                state,
                actuation_of(acts, c),
                path,
                task_of(tasks, c),
                out,
                actions,
                b,
            )
        lo, hi = next_range(claims, gen, lo, hi)


@kernel
def _mixed_episode_resident(mailbox, claims, spins, seen, actions_like, next_double, *args):
    """:func:`formation_env.core.sim._episode_resident` with copy ``b`` on its scenario ``episodes.scenario[b]``."""
    starts = Start(*args[EPISODES_END:START_END])
    state, acts, paths, tasks, out = _unpack(args[START_END:])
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
                c = ep.scenario[b]
                path = path_of(paths, c)
                act, task = actuation_of(acts, c), task_of(tasks, c)
                episode_copy(ep, next_double, start_of(starts, c), state, act, path, task, out, actions, b)
            lo, hi = next_range(claims, step, lo, hi)
        leave(mailbox)


def check_pool(configs: Sequence[FormationConfig], name: str = "pool") -> list[FormationConfig]:
    """The configs of a pool, checked to share what one batch's arrays, spaces and wheels need.

    Errors name the argument (``name``), the entry and the field, e.g. ``pool[3].n_robots``.
    """
    if isinstance(configs, (str, bytes, FormationConfig)) or not isinstance(configs, Sequence):
        raise TypeError(f"{name}: expected a sequence of FormationConfig, got {type(configs).__name__}")
    configs = list(configs)
    if not configs:
        raise ValueError(f"{name}: expected at least one FormationConfig, got an empty sequence")
    for k, cfg in enumerate(configs):
        if not isinstance(cfg, FormationConfig):
            raise TypeError(f"{name}[{k}]: expected a FormationConfig, got {type(cfg).__name__}")
    first = configs[0]
    shared = {
        "n_robots": lambda c: c.n_robots,
        "observation_degree": lambda c: c.observation_degree,
        "preview": lambda c: tuple(c.preview),
        "dt": lambda c: c.dt,
        "faults": lambda c: c.faults,
        # the wheel geometry: resets turn given twists into wheel speeds, and the faults clip, with configs[0]'s
        "wheel_alpha": lambda c: c.wheel_alpha,
        "wheel_base": lambda c: c.wheel_base,
        "wheel_speed_limit": lambda c: c.wheel_speed_limit,
    }
    for k, cfg in enumerate(configs[1:], start=1):
        for field, get in shared.items():
            if get(cfg) != get(first):
                raise ValueError(
                    f"{name}[{k}].{field}: expected {get(first)!r} as in {name}[0] (one batch shares the team "
                    f"size, observation layout, dt, faults and wheels), got {get(cfg)!r}"
                )
    return configs


class MixedSim(FormationSim):
    """:class:`FormationSim` whose copies run scenarios of a pool: copy ``b`` runs ``configs[scenario[b]]``.

    Args:
        configs: the pool (checked by :func:`check_pool`; ``name`` is the argument its errors name).
        batch: number of copies.
        scenario: the initial scenario of each copy (default ``b % len(configs)``); change it with
            :meth:`assign`, then reset the copies moved.

    ``config`` (the base class's) is ``configs[0]``; ``path_end`` is per copy, ``(B,)``.
    """

    def __init__(self, configs: Sequence[FormationConfig], batch: int = 1, scenario: Any = None, name: str = "pool"):
        self.configs = check_pool(configs, name)
        super().__init__(self.configs[0], batch)
        self.members = [FormationSim(cfg, batch=1) for cfg in self.configs]
        self._paths = stack_paths([m.path.tables for m in self.members])
        self._tasks = stack_tuples(Task, [m.task for m in self.members])
        self._actuations = stack_tuples(Actuation, [m.actuation for m in self.members])
        self._starts = stack_tuples(Start, [m.start_constants for m in self.members])
        self._pool_end = np.array([m.path_end for m in self.members])
        self.scenario = np.zeros(batch, dtype=np.int64)
        self.assign(np.arange(batch), np.arange(batch) % len(self.configs) if scenario is None else scenario)

    @property
    def pool_size(self) -> int:
        return len(self.configs)

    def assign(self, copies: Any, scenario: Any) -> None:
        """Move ``copies`` to the pool's scenarios ``scenario`` (reset them before stepping)."""
        idx = np.asarray(copies, dtype=np.int64).reshape(-1)
        which = np.broadcast_to(np.asarray(scenario, dtype=np.int64), idx.shape)
        if which.size and (which.min() < 0 or which.max() >= self.pool_size):
            raise ValueError(f"scenario: expected indices in [0, {self.pool_size}), got {which.tolist()}")
        self.scenario[idx] = which
        self.path_end = self._pool_end[self.scenario]

    def initial_arrays(self, rngs: list[np.random.Generator], copies: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Copy ``copies[k]``'s initial poses and ``s`` (its own scenario's rule), drawn from ``rngs[k]``."""
        idx = np.arange(len(rngs)) if copies is None else np.asarray(copies, dtype=np.int64).reshape(-1)
        drawn = [self.members[self.scenario[b]].initial_arrays([rng]) for b, rng in zip(idx.tolist(), rngs)]
        n = self.n
        poses = np.array([d[0][0] for d in drawn]).reshape(len(drawn), n, 3)
        return poses, np.array([d[1][0] for d in drawn]).reshape(len(drawn), n)

    def _wrap(self, copies: np.ndarray, s: np.ndarray) -> np.ndarray:
        return np.array([self.members[self.scenario[b]].path.wrap(row) for b, row in zip(copies.tolist(), s)])

    def _reset_outputs(self, copies: np.ndarray, out: Outputs) -> None:
        threads.run_on_ranges(_mixed_reset_kernel, len(copies), copies, self.scenario, *self._kernel_args(out))

    def _step_episodes(self, actions: np.ndarray, next_double: Any, episodes: Episodes, out: Outputs) -> None:
        args = (next_double, *episodes, *self._starts, *self._kernel_args(out))
        self._run_episodes(_mixed_episode_kernel, _mixed_episode_resident, actions, args, episodes, out)

    def _start(self, copies: np.ndarray, u: np.ndarray, out: Outputs) -> None:
        _mixed_start_kernel(copies, u, self.scenario, *self._starts, *self._kernel_args(out))

    def _step(self, actions: np.ndarray, out: Outputs) -> None:
        threads.run_on_ranges(_mixed_step_kernel, self.batch, actions, self.scenario, *self._kernel_args(out))

    def _split_step(self, first: np.ndarray, actions: np.ndarray, fractions: np.ndarray, out: Outputs) -> None:
        _mixed_split_step_kernel(first, actions, fractions, self.scenario, *self._kernel_args(out))

    def _constants(self) -> tuple:
        return (*self._actuations, *self._paths, *self._tasks)
