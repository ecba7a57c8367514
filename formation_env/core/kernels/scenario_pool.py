"""A pool of scenarios of one team size, stacked for the kernels: the single config is a pool of one.

A batch's copies may follow different scenarios (a training family's pool): the same team size,
observation layout, ``dt``, faults and wheels; any path, offsets, graph, spacings and speed. Copy
``b`` runs scenario ``scenario[b]``. The scenarios' constants are stacked along a leading pool axis
(path tables padded to the longest, the task, actuation and start per scenario), and the kernels
take copy ``b``'s slices (``path_of``, ``task_of``, ...) before the per-copy physics and task, so a
copy steps exactly as a batch of its scenario alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from formation_env.core.kernels.physics import Actuation
from formation_env.core.kernels.start import Start
from formation_env.core.kernels.task import Task
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.kinematics import WheelGeometry
from formation_env.core.model.path_tables import PathTables
from formation_env.core.runtime.jit import helper, inline

__all__ = [
    "PathStack",
    "ScenarioConstants",
    "actuation_of",
    "check_pool",
    "path_of",
    "stack_paths",
    "stack_tuples",
    "start_of",
    "task_of",
]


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
    clearance: np.ndarray  # (P, 2, m_max)
    clearance_floor: np.ndarray  # (P, 2)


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
        _stack([t.clearance for t in tables]),
        _stack([t.clearance_floor for t in tables]),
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
        p.clearance[c, :, :m],
        p.clearance_floor[c],
    )


@helper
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


@helper
def actuation_of(a: Actuation, c: int) -> Actuation:
    return Actuation(a.twist_per_action[c], a.wheel_limit[c], a.s_dot_scale[c], a.dt[c])


@helper
def start_of(s: Start, c: int) -> Start:
    return Start(s.lead[c], s.formation_s[c], s.s_noise[c], s.half_width[c], s.q[c])


class ScenarioConstants:
    """One config's constants, as the kernel reads them (stacked over a pool by :class:`formation_env.core.sim.FormationSim`)."""

    def __init__(self, config: FormationConfig, geometry: WheelGeometry):
        self.path = config.resolved_path
        self.formation_positions = config.graph.formation_positions()  # s^c, leader at 0
        nbr_idx, nbr_mask, nbr_p = config.graph.neighbour_table(config.observation_degree)  # (N, D)
        q = np.asarray(config.offsets, dtype=np.float64)
        self.task = Task(
            q,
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
            geometry.inverse * config.wheel_speed_limit,
            float(config.wheel_speed_limit),
            0.5 * config.virtual_speed_limit,
            float(config.dt),
        )
        sc = self.formation_positions
        closed = self.path.closed
        self.start = Start(
            float(config.start_s if closed else config.start_s - sc.min() + config.init_s_noise),
            np.asarray(sc, dtype=np.float64),
            float(config.init_s_noise),
            np.array([config.init_position_noise, config.init_position_noise, config.init_heading_noise]),
            q,
        )
        # open paths: an episode ends once a virtual vehicle is within one step at s_dot_max of the end
        # (one more step would clamp it there); closed paths never end this way
        self.path_end = np.inf if closed else self.path.length - config.virtual_speed_limit * config.dt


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
