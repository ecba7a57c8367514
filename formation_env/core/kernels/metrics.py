"""Compiled metrics of a robot: formation, cross-track, heading and speed errors, and its speed.

Measured from the robots' projections onto the path (``state.s_proj`` and ``state.proj_frame``, set
by :func:`formation_env.core.kernels.physics.project`), not from the virtual vehicles the
observation and the reward use: they say how well the team keeps the formation along the path,
whatever the virtual vehicles do. Written into ``metrics[b, i]`` in the layout of
:mod:`formation_env.core.model.layout` (``METRIC_FIELDS``).
"""

from __future__ import annotations

import numpy as np

from formation_env.core.kernels.physics import State
from formation_env.core.kernels.task import Task
from formation_env.core.model.kinematics import wrap_angle1
from formation_env.core.model.layout import CROSS_TRACK_ERROR, FORMATION_ERROR, HEADING_ERROR, SPEED, SPEED_ERROR
from formation_env.core.model.path_tables import PathTables
from formation_env.core.runtime.jit import helper, inline

__all__ = ["geometric_metrics", "write_metrics"]


@helper
def geometric_metrics(state: State, path: PathTables, task: Task, b: int, i: int, u_f: float, m: np.ndarray):
    """Cross-track, heading and speed errors of robot ``i`` from its projection onto the path, into ``m[b, i]``.

    The path at the projection is the tracker's (``state.proj_frame``, :func:`formation_env.core.kernels.physics.project`).
    """
    x, y, th = state.pose[b, i, 0], state.pose[b, i, 1], state.pose[b, i, 2]
    pf = state.proj_frame
    xq, yq, thq, kq, cq, sq = pf[b, i, 0], pf[b, i, 1], pf[b, i, 2], pf[b, i, 3], pf[b, i, 4], pf[b, i, 5]
    lateral = (-sq * (x - xq) + cq * (y - yq)) / np.sqrt(cq * cq + sq * sq)  # a blended tangent is unit to ~1e-6
    m[b, i, CROSS_TRACK_ERROR] = abs(lateral - task.q[i])
    m[b, i, HEADING_ERROR] = abs(wrap_angle1(th - thq))
    m[b, i, SPEED_ERROR] = abs(u_f - task.speed * (1.0 - kq * task.q[i]))  # eq. (2) at the projection
    m[b, i, SPEED] = u_f


@inline  # into observe_copy, its one caller (see step.py)
def write_metrics(
    state: State, path: PathTables, task: Task, b: int, i: int, u_f: float, spacing_max: float, m: np.ndarray
) -> None:
    """Every metric of robot ``i``, moving at ``u_f``, into ``m[b, i]``.

    ``spacing_max``: ``max_j |e_ij|`` on the projections (:func:`~formation_env.core.kernels.error_state.spacing_errors`).
    """
    m[b, i, FORMATION_ERROR] = spacing_max
    geometric_metrics(state, path, task, b, i, u_f, m)
