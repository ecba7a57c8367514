"""Compiled error states: a robot's error against its reference (eq. (7)-(9)), the inputs a step realised (eq. (8)), and the spacing error between neighbours (eq. (10)).

The observation, the reward and the metrics all read these; none computes an error of its own.
"""

from __future__ import annotations

import numpy as np

from formation_env.core.kernels.physics import State
from formation_env.core.kernels.task import Task
from formation_env.core.model.kinematics import offset_point, wrap_angle1
from formation_env.core.model.path_tables import PathTables, wrap_ds
from formation_env.core.runtime.jit import helper

__all__ = ["error_state", "realised_inputs", "spacing_error", "spacing_errors"]


@helper
def error_state(x, y, th, u, v, xp, yp, thp, qi):
    """Eq. (7)-(9): error of a robot at ``(x, y, th)`` moving with body velocity ``(u, v)``.

    Returns:
        ``(x_e, y_e, phi_e, theta_e, u_f, phi, dx, dy)``: the position error in the Serret-Frenet
        frame of the offset path, the errors of the direction of motion and of the heading, the
        forward speed, the direction of motion, and the world-frame offset from the reference point.

    A robot at rest has no direction of motion (``phi = theta + arctan(v / u)`` is undefined at
    ``u_f = 0``): the ``phi`` returned is NaN, so that :func:`realised_inputs` realises no turn into
    or out of rest, while the observed ``phi_e`` takes the heading for it, as it always has.
    """
    xr, yr = offset_point(xp, yp, thp, qi)  # eq. (1)
    dx, dy = x - xr, y - yr
    c, sn = np.cos(thp), np.sin(thp)
    u_f = np.sqrt(u * u + v * v)
    phi = th + np.arctan2(v, u)  # direction of motion (the heading at rest, where arctan2(0, 0) = 0)
    moving = phi if u_f > 0.0 else np.nan
    return c * dx + sn * dy, -sn * dx + c * dy, wrap_angle1(phi - thp), wrap_angle1(th - thp), u_f, moving, dx, dy


@helper
def realised_inputs(u_f, phi_e, phi, phi_prev, omega, eta, eta_prev, kp, scale, s_dot, dt):
    """Eq. (8): the inputs ``u_1..u_4`` a step realised, by finite differences over ``dt``.

    ``u_3 = omega - omega_r`` with ``omega_r = k_p(s) s_dot``, the turn rate of the virtual
    vehicle's tangent, so that ``theta_e_dot = u_3`` exactly as eq. (9) writes it (the NMPC's
    prediction model reads ``u_3`` the same way). A step that starts or ends at rest (``phi`` or
    ``phi_prev`` NaN: no direction of motion) realises no turn: ``phi_dot = 0``.
    """
    l_dot = s_dot * scale  # eq. (4)
    u1 = u_f * np.cos(phi_e) - l_dot
    turn = 0.0 if np.isnan(phi) or np.isnan(phi_prev) else wrap_angle1(phi - phi_prev)
    u2 = turn / dt - kp / scale * l_dot  # phi_dot - k(l) l_dot
    u3 = omega - kp * s_dot
    u4 = (eta - eta_prev) / dt  # a - u_r_dot
    return u1, u2, u3, u4


@helper
def spacing_error(length: float, closed: bool, s_i: float, s_j: float, p_ij: float) -> float:
    """``e_ij = s_i - s_j + p_ij`` (eq. (10)) between robots at arc lengths ``s_i`` and ``s_j``, wrapped on a closed path."""
    return wrap_ds(length, closed, s_i - s_j + p_ij)


@helper
def spacing_errors(state: State, path: PathTables, task: Task, b: int, i: int):
    """Robot ``i``'s spacing errors to its neighbours, reduced: ``(sum_j e_ij^2, max_j |e_ij|)`` (zeros without neighbours).

    The sum is over ``e_ij`` on the virtual vehicles (``state.s``), for the cost of eq. (10); the
    maximum over ``e_ij`` on the robots' projections onto the path (``state.s_proj``), for the metric.
    One loop over the slots serves both: each extra helper taking the named tuples costs the first
    ``reset()`` about half a second of compilation.
    """
    total, worst = 0.0, 0.0
    for k in range(task.nbr_idx.shape[1]):
        if task.nbr_mask[i, k] != 0.0:
            j, p = task.nbr_idx[i, k], task.nbr_p[i, k]
            e = spacing_error(path.length, path.closed, state.s[b, i], state.s[b, j], p)
            total += e * e
            worst = max(worst, abs(spacing_error(path.length, path.closed, state.s_proj[b, i], state.s_proj[b, j], p)))
    return total, worst
