"""Compiled start of an episode: a copy's virtual vehicles and poses from its seeded uniform draws.

A copy draws ``4 N`` uniforms in ``[0, 1)`` (``Generator.random``): the first ``N`` spread the virtual
vehicles about the formation's place on the path, the other ``3 N`` spread the poses ``(x, y,
theta)`` about the reference poses of eq. (1). :func:`start_copy` turns a row of draws into a
state; :meth:`formation_env.core.sim.FormationSim.initial_arrays` and the kernel's starts both call it,
so an initial state returned to Python and one written straight into the batch are the same numbers.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_env.core.kernels.physics import State, at_rest
from formation_env.core.model.kinematics import offset_point, wrap_angle1
from formation_env.core.model.path_tables import PathTables, lookup, wrap_s
from formation_env.core.runtime.jit import helper

DRAWS_PER_ROBOT = 4  # uniforms a robot's start takes: its virtual vehicle, then x, y, theta


class Start(NamedTuple):
    """How an episode starts: the formation's place on the path and the spreads of the draws."""

    lead: float  # [m] the leader's virtual vehicle before the spread
    formation_s: np.ndarray  # (N,): s^c, each virtual vehicle's place relative to the leader [m]
    s_noise: float  # [m] half-width of the virtual vehicles' uniform spread
    half_width: np.ndarray  # (3,): half-widths of the poses' uniform spread (x, y [m], theta [rad])
    q: np.ndarray  # (N,): lateral offsets of the reference poses [m]


@helper
def start_copy(start: Start, path: PathTables, u: np.ndarray, k: int, s: np.ndarray, pose: np.ndarray, b: int) -> None:
    """Row ``k`` of the draws ``u`` ``(K, 4 N)`` to ``s[b]`` ``(N,)`` and ``pose[b]`` ``(N, 3)``.

    The arithmetic is in the order of ``lead + s^c + uniform(-w, w)`` and ``reference + uniform(-1, 1)
    * half_width``, where ``uniform(lo, hi)`` is ``lo + (hi - lo) * u``, as a Generator computes it.
    """
    n = s.shape[1]
    w = start.s_noise
    for i in range(n):
        si = wrap_s(path.length, path.closed, start.lead + start.formation_s[i] + (-w + (w - -w) * u[k, i]))
        xp, yp, thp, _ = lookup(path, si)
        xr, yr = offset_point(xp, yp, thp, start.q[i])
        base = n + 3 * i
        s[b, i] = si
        pose[b, i, 0] = xr + (-1.0 + 2.0 * u[k, base]) * start.half_width[0]
        pose[b, i, 1] = yr + (-1.0 + 2.0 * u[k, base + 1]) * start.half_width[1]
        pose[b, i, 2] = wrap_angle1(thp + (-1.0 + 2.0 * u[k, base + 2]) * start.half_width[2])


@helper
def restart_copy(start: Start, path: PathTables, u: np.ndarray, k: int, state: State, b: int) -> None:
    """Copy ``b`` of the batch started at rest from row ``k`` of the draws ``u``."""
    start_copy(start, path, u, k, state.s, state.pose, b)
    at_rest(state, b)


def draws(rngs: list[np.random.Generator], n_robots: int) -> np.ndarray:
    """The start draws ``(K, 4 N)`` of ``K`` copies, row ``k`` from ``rngs[k]`` (what a single copy draws)."""
    u = np.empty((len(rngs), DRAWS_PER_ROBOT * n_robots))
    for k, rng in enumerate(rngs):
        rng.random(out=u[k])
    return u
