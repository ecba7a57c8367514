"""Compiled task of the batch: error states (eq. (7)-(9)), stage cost (eq. (10)), observation, metrics.

One small function per equation; :func:`observe_copy` writes every output of a copy's step in place, in the
layout of :mod:`formation_env.core.model.layout`. Physics (motion, projection) is in
:mod:`formation_env.core.kernels.physics`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_env.core.kernels.physics import State, project
from formation_env.core.model.kinematics import offset_point, wrap_angle1
from formation_env.core.model.layout import (
    CROSS_TRACK_ERROR,
    ETA,
    FORMATION_ERROR,
    HEADING_ERROR,
    KAPPA,
    N_OWN,
    N_SLOT,
    PHI_E,
    PROGRESS,
    S_DOT,
    SLOT_ERROR,
    SLOT_MASK,
    SLOT_REL_X,
    SLOT_REL_Y,
    SLOT_S_DOT,
    SPEED,
    SPEED_ERROR,
    TERM_FORMATION,
    TERM_INPUT,
    TERM_STATE,
    THETA_E,
    U_R,
    X_E,
    Y_E,
)
from formation_env.core.model.path_tables import PathTables, lookup, wrap_ds, wrap_s
from formation_env.core.runtime.jit import helper, inline


class Task(NamedTuple):
    """Constants of the task: offsets, weights of eq. (10), speeds, preview, neighbour table."""

    q: np.ndarray  # (N,): lateral offsets q_i [m]
    state_w: np.ndarray  # (5,): diag Q of eq. (10)
    input_w: np.ndarray  # (4,): diag R of eq. (10)
    formation_w: float  # W of eq. (10)
    speed: float  # [m/s] u_o
    dt: float  # [s] control period
    lookahead: np.ndarray  # (P,): curvature preview distances [m]
    nbr_idx: np.ndarray  # (N, D): neighbour index per slot (self where padded)
    nbr_mask: np.ndarray  # (N, D): 1 where the slot is used
    nbr_p: np.ndarray  # (N, D): p_ij towards the neighbour [m]
    max_error: float  # [m] terminate when a robot is farther than this from its reference pose


class Outputs(NamedTuple):
    """What a step produces, arrays shaped ``(B, N, ...)`` written in place (layouts in :mod:`formation_env.core.model.layout`)."""

    obs: np.ndarray  # (B, N, obs_dim)
    reward_terms: np.ndarray  # (B, N, N_TERM): state, input, formation parts of L_i dt (>= 0)
    reward: np.ndarray  # (B, N): -L_i dt
    metrics: np.ndarray  # (B, N, N_METRIC)
    terminated: np.ndarray  # (B,) bool: a robot strayed beyond max_error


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
def quadratic(w, a0, a1, a2, a3, a4):
    """``sum_k w_k a_k^2`` over up to five terms (pad ``w`` and ``a`` with zeros)."""
    total = w[0] * a0 * a0 + w[1] * a1 * a1 + w[2] * a2 * a2 + w[3] * a3 * a3
    return total + (w[4] * a4 * a4 if w.shape[0] > 4 else 0.0)


@helper
def neighbour_slots(state: State, path: PathTables, task: Task, b: int, i: int, obs: np.ndarray, base: int):
    """Write robot ``i``'s neighbour slots into ``obs[b, i]`` from ``base`` on; return ``(sum_j e_ij^2, max_j |e_ij| geometric)``.

    ``e_ij = s_i - s_j + p_ij`` on the virtual vehicles (eq. (10)) for the cost and the observation;
    on the robots' projections onto the path for the metric.
    """
    pose, s = state.pose, state.s
    ct, st = np.cos(pose[b, i, 2]), np.sin(pose[b, i, 2])
    cost, metric = 0.0, 0.0
    for k in range(task.nbr_idx.shape[1]):
        at = base + N_SLOT * k
        if task.nbr_mask[i, k] == 0.0:
            for f in range(N_SLOT):
                obs[b, i, at + f] = 0.0
            continue
        j = task.nbr_idx[i, k]
        e = wrap_ds(path.length, path.closed, s[b, i] - s[b, j] + task.nbr_p[i, k])
        cost += e * e
        rx, ry = pose[b, j, 0] - pose[b, i, 0], pose[b, j, 1] - pose[b, i, 1]
        obs[b, i, at + SLOT_MASK] = 1.0
        obs[b, i, at + SLOT_ERROR] = e
        obs[b, i, at + SLOT_S_DOT] = state.s_dot[b, j]
        obs[b, i, at + SLOT_REL_X] = ct * rx + st * ry  # in robot i's body frame
        obs[b, i, at + SLOT_REL_Y] = -st * rx + ct * ry
        ep = abs(wrap_ds(path.length, path.closed, state.s_proj[b, i] - state.s_proj[b, j] + task.nbr_p[i, k]))
        metric = max(metric, ep)
    return cost, metric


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


@inline
def observe_copy(state: State, path: PathTables, task: Task, out: Outputs, first: bool, b: int) -> None:
    """Observation, stage-cost terms (eq. (10)) and reward, metrics and termination of copy ``b``, in place.

    ``first``: a reset (no previous step: no realised inputs, and the projection searched from the
    virtual vehicle). Each robot's previous ``phi`` and ``eta`` are read before they are overwritten.

    Outputs are written element by element, ``out.obs[b, i, X_E]``, never through a view such as
    ``out.obs[b, i]``: a view takes a reference to its array (an atomic count), which threads stepping
    different copies would contend for.
    """
    o, terms = out.obs, out.reward_terms
    n_ahead = task.lookahead.shape[0]
    out.terminated[b] = False
    project(state, path, b, first)
    for i in range(state.pose.shape[1]):
        x, y, th = state.pose[b, i, 0], state.pose[b, i, 1], state.pose[b, i, 2]
        u, v, omega = state.twist[b, i, 0], state.twist[b, i, 1], state.twist[b, i, 2]
        qi = task.q[i]
        xp, yp, thp, kp = lookup(path, state.s[b, i])
        x_e, y_e, phi_e, theta_e, u_f, phi, dx, dy = error_state(x, y, th, u, v, xp, yp, thp, qi)
        scale = 1.0 - kp * qi  # eq. (4): dl/ds
        u_r = task.speed * scale  # eq. (2)
        eta = u_f - u_r
        o[b, i, X_E], o[b, i, Y_E], o[b, i, PHI_E], o[b, i, THETA_E], o[b, i, ETA] = x_e, y_e, phi_e, theta_e, eta
        o[b, i, U_R], o[b, i, S_DOT], o[b, i, KAPPA] = u_r, state.s_dot[b, i], kp
        o[b, i, PROGRESS] = wrap_s(path.length, path.closed, state.s[b, i]) / path.length
        for k in range(n_ahead):
            o[b, i, N_OWN + k] = lookup(path, state.s[b, i] + task.lookahead[k])[3]
        if first:
            u1 = u2 = u3 = u4 = 0.0
        else:
            u1, u2, u3, u4 = realised_inputs(
                u_f, phi_e, phi, state.phi[b, i], omega, eta, state.eta[b, i], kp, scale, state.s_dot[b, i], task.dt
            )
        form_cost, form_metric = neighbour_slots(state, path, task, b, i, o, N_OWN + n_ahead)
        term_state = task.dt * quadratic(task.state_w, x_e, y_e, phi_e, theta_e, eta)  # eq. (10)
        term_input = task.dt * quadratic(task.input_w, u1, u2, u3, u4, 0.0)
        term_formation = task.dt * task.formation_w * form_cost
        terms[b, i, TERM_STATE], terms[b, i, TERM_INPUT], terms[b, i, TERM_FORMATION] = (
            term_state,
            term_input,
            term_formation,
        )
        out.reward[b, i] = -(term_state + term_input + term_formation)
        out.metrics[b, i, FORMATION_ERROR] = form_metric
        geometric_metrics(state, path, task, b, i, u_f, out.metrics)
        state.phi[b, i] = phi
        state.eta[b, i] = eta
        if dx * dx + dy * dy > task.max_error * task.max_error:
            out.terminated[b] = True
