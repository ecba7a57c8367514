"""Compiled physics of the batch: wheels and robot motion (eq. (5)-(6)), virtual vehicles, projection.

Nothing here knows the task: its errors, observation, costs, metrics and termination are in
:mod:`~formation_env.core.kernels.error_state`, :mod:`~formation_env.core.kernels.observation`,
:mod:`~formation_env.core.kernels.reward`, :mod:`~formation_env.core.kernels.metrics` and
:mod:`~formation_env.core.kernels.step`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_env.core.model.kinematics import advance_pose, wrap_angle1
from formation_env.core.model.path_tables import (
    REACQUIRE_MARGIN,
    RESET_WINDOW,
    PathTables,
    frame,
    may_be_nearer,
    search,
    track,
    wrap_s,
)
from formation_env.core.runtime.jit import helper, inline

PROJECTION_WINDOW = 1.0  # [m] arc length searched around the last projection (a step moves < 0.3 m)


class State(NamedTuple):
    """The batch's state, arrays shaped ``(B, N, ...)`` and written in place by the kernels."""

    pose: np.ndarray  # (B, N, 3): x, y [m], theta [rad]
    twist: np.ndarray  # (B, N, 3): body twist u, v [m/s], omega [rad/s] held over the last step
    wheels: np.ndarray  # (B, N, 3): wheel speeds nu_1..nu_3 [m/s] of eq. (6)
    s: np.ndarray  # (B, N): virtual vehicles' arc lengths [m]
    s_dot: np.ndarray  # (B, N): their speeds over the last step [m/s]
    phi: np.ndarray  # (B, N): direction of motion at the last observation [rad] (for u_2 of eq. (8)); NaN at rest
    eta: np.ndarray  # (B, N): speed error at the last observation [m/s] (for u_4 of eq. (8))
    s_proj: np.ndarray  # (B, N): the robots' closest points on the path [m] (for the metrics)
    proj_frame: np.ndarray  # (B, N, 6): the path there: x, y [m], theta [rad], kappa [1/m], cos, sin theta


class Actuation(NamedTuple):
    """How an action in ``[-1, 1]^4`` maps to wheel speeds, body twist and virtual-vehicle speed."""

    twist_per_action: np.ndarray  # (3, 3): inverse of eq. (6) times the wheel limit
    wheel_limit: float  # [m/s] nu_max
    s_dot_scale: float  # [m/s] s_dot = (a_3 + 1) * s_dot_scale, i.e. half of s_dot_max
    dt: float  # [s] control period


@helper
def advance_copy(state: State, act: Actuation, path: PathTables, actions: np.ndarray, b: int, dt: float) -> None:
    """Apply copy ``b``'s ``actions`` (B, N, 4) for ``dt`` (a period, or a part of it under computation latency):
    clip, wheels (eq. (6)), exact pose update (eq. (5)), virtual vehicles."""
    pose, twist, wheels = state.pose, state.twist, state.wheels
    for i in range(pose.shape[1]):
        a0 = min(max(actions[b, i, 0], -1.0), 1.0)
        a1 = min(max(actions[b, i, 1], -1.0), 1.0)
        a2 = min(max(actions[b, i, 2], -1.0), 1.0)
        a3 = min(max(actions[b, i, 3], -1.0), 1.0)
        wheels[b, i, 0] = a0 * act.wheel_limit  # |nu| <= nu_max by construction
        wheels[b, i, 1] = a1 * act.wheel_limit
        wheels[b, i, 2] = a2 * act.wheel_limit
        m = act.twist_per_action
        for r in range(3):
            twist[b, i, r] = m[r, 0] * a0 + m[r, 1] * a1 + m[r, 2] * a2
        state.s_dot[b, i] = (a3 + 1.0) * act.s_dot_scale
        x, y, th = advance_pose(
            pose[b, i, 0], pose[b, i, 1], pose[b, i, 2], twist[b, i, 0], twist[b, i, 1], twist[b, i, 2], dt
        )
        pose[b, i, 0] = x
        pose[b, i, 1] = y
        pose[b, i, 2] = wrap_angle1(th)
        state.s[b, i] = wrap_s(path.length, path.closed, state.s[b, i] + state.s_dot[b, i] * dt)


@helper
def at_rest(state: State, b: int) -> None:
    """Copy ``b``'s robots at rest: no twist, no wheel speed, virtual vehicles stopped."""
    for i in range(state.pose.shape[1]):
        for j in range(3):
            state.twist[b, i, j] = 0.0
            state.wheels[b, i, j] = 0.0
        state.s_dot[b, i] = 0.0


@inline
def project(state: State, path: PathTables, b: int, first: bool) -> None:
    """Each robot of copy ``b`` projected onto the path, tracked from the last step.

    Newton's method from the last projection (:func:`formation_env.core.model.path_tables.track`): the
    local closest point it reaches, which keeps the projection continuous (inside a tight turn it
    can differ from the closest point of the whole window). Where Newton gives up (near a centre of
    curvature, a root beyond the window, no convergence), a scan of ``PROJECTION_WINDOW`` around the
    last projection, refined by Newton (:func:`formation_env.core.model.path_tables.search`). Only the
    metrics read the projection. At a reset (``first``) the search starts from the robot's own
    virtual vehicle and stays within ``RESET_WINDOW``: a robot starts near its reference, and where a
    path crosses itself a global search could pick the other branch, half a lap away (the refinement
    after the scan went on beyond the window: a robot at 2.3 m from its reference at a figure eight's
    crossing, nearer a lobe's tip, was projected onto the tip, a quarter lap away).

    A local closest point can be the wrong one for good: a robot driving onto its path from a lobe's
    far side drags it along the lobe onto the other branch of the crossing, where it stays a local
    minimum of the distance while the robot follows its own branch a metre or two away. So the
    projection is searched again as at a reset, around the virtual vehicle (:func:`reacquire`), and
    moves to the point that search finds where that is nearer to the robot by ``REACQUIRE_MARGIN``:
    where the path's clearance says that a point within two windows of arc length may be
    (:func:`formation_env.core.model.path_tables.may_be_nearer`: no look-up while the robot is nearer its
    projection than the least clearance, as on most steps), and after a scan that Newton did not
    refine (its point need not be a local closest point, on whose normal the robot lies). The margin
    keeps the projection continuous where two points of the robot's stretch of path are about as
    near. A projection farther than ``RESET_WINDOW`` from the virtual vehicle, off the robot's
    stretch of path (on another branch, or far from a robot lagging its vehicle), gives way to any
    nearer point of the window: at the crossing, where both branches are about as near, the robot's
    own. Searching around the virtual vehicle rather than the whole path keeps the projection on the
    robot's branch (a robot at an offset ``q`` passes the other branch of a crossing up to ``|q|``
    nearer to it than to its own), and costs a window rather than the path.
    """
    window = RESET_WINDOW if first else PROJECTION_WINDOW
    pf = state.proj_frame
    for i in range(state.pose.shape[1]):
        x, y = state.pose[b, i, 0], state.pose[b, i, 1]
        if first:
            start = state.s[b, i]
            at = frame(path, start)
        else:
            start = state.s_proj[b, i]
            at = (pf[b, i, 0], pf[b, i, 1], pf[b, i, 2], pf[b, i, 3], pf[b, i, 4], pf[b, i, 5])
        s, converged, fr = track(path, x, y, start, at, window)
        if not converged:
            s, fr, converged = search(path, x, y, start, window, window if first else np.inf, np.inf)
        vehicle = state.s[b, i]
        apart = abs(s - vehicle)  # [m] along the path, the shorter way round a loop
        if path.closed:
            apart = min(apart, path.length - apart)
        # a scanned point that Newton did not refine need not be a local closest point, on whose normal
        # the robot lies: the clearance tells nothing about it
        if not converged or apart > RESET_WINDOW or may_be_nearer(path, x, y, s, fr):
            s, fr = reacquire(path, x, y, vehicle, s, fr, 0.0 if apart > RESET_WINDOW else REACQUIRE_MARGIN)
        state.s_proj[b, i] = s
        pf[b, i, 0], pf[b, i, 1], pf[b, i, 2], pf[b, i, 3], pf[b, i, 4], pf[b, i, 5] = fr


@helper
def reacquire(path: PathTables, x: float, y: float, vehicle: float, s: float, fr: tuple, margin: float):
    """``(s, fr)``, or the closest point within ``RESET_WINDOW`` of arc length of the virtual vehicle at
    ``vehicle`` and its frame where that is nearer to ``(x, y)`` by ``margin`` [m].

    The scan counts only the samples that may give a point that near (the nearest point of the path
    lies within half a sample's spacing of a sample), which skips most of its blocks.
    """
    tracked = np.sqrt((x - fr[0]) ** 2 + (y - fr[1]) ** 2)
    if tracked - margin <= 0.0:
        return s, fr
    count = path.search_idx.shape[0]
    spacing = path.search_idx[1] * path.h if count > 1 else path.length
    found, at, _ = search(path, x, y, vehicle, RESET_WINDOW, RESET_WINDOW, tracked - margin + spacing)
    if found >= 0.0 and np.sqrt((x - at[0]) ** 2 + (y - at[1]) ** 2) < tracked - margin:
        return found, at
    return s, fr
