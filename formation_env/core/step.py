"""Compiled per-step kernels of :class:`formation_env.core.sim.FormationSim`.

Each loops over ``(batch, robot)`` and writes into arrays the caller owns; the equations are the
paper's, cited inline. Path look-ups use the tables of :mod:`formation_env.core.paths`.
"""

from __future__ import annotations

import numpy as np

from formation_env.core._jit import jit
from formation_env.core.kinematics import advance_pose
from formation_env.core.paths import closest, lookup, wrap_ds, wrap_s

TWO_PI = 2.0 * np.pi
N_OWN = 9  # x_e, y_e, phi_e, theta_e, eta, u_r, s_dot, progress, kappa
N_SLOT = 5  # mask, formation_error, s_dot, rel_x, rel_y
PROJECTION_WINDOW = 1.0  # [m] arc length scanned around the last projection (a step moves < 0.3 m)


@jit
def wrap_angle(a: float) -> float:
    """Angle into ``[-pi, pi)``."""
    return (a + np.pi) % TWO_PI - np.pi


@jit
def advance(pose, twist, wheels, s, s_dot, actions, twist_per_action, wheel_limit, s_dot_scale, dt, length, closed):
    """Apply ``actions`` (B, N, 4) for ``dt``: clip, wheels (eq. (6)), exact pose update (eq. (5)), s."""
    for b in range(pose.shape[0]):
        for i in range(pose.shape[1]):
            a0 = min(max(actions[b, i, 0], -1.0), 1.0)
            a1 = min(max(actions[b, i, 1], -1.0), 1.0)
            a2 = min(max(actions[b, i, 2], -1.0), 1.0)
            a3 = min(max(actions[b, i, 3], -1.0), 1.0)
            wheels[b, i, 0] = a0 * wheel_limit  # |nu| <= nu_max by construction
            wheels[b, i, 1] = a1 * wheel_limit
            wheels[b, i, 2] = a2 * wheel_limit
            for r in range(3):
                twist[b, i, r] = twist_per_action[r, 0] * a0 + twist_per_action[r, 1] * a1 + twist_per_action[r, 2] * a2
            s_dot[b, i] = (a3 + 1.0) * s_dot_scale
            x, y, th = advance_pose(
                pose[b, i, 0], pose[b, i, 1], pose[b, i, 2], twist[b, i, 0], twist[b, i, 1], twist[b, i, 2], dt
            )
            pose[b, i, 0] = x
            pose[b, i, 1] = y
            pose[b, i, 2] = wrap_angle(th)
            s[b, i] = wrap_s(length, closed, s[b, i] + s_dot[b, i] * dt)


@jit
def observe(
    pose, twist, s, s_dot, phi_prev, eta_prev, first,
    table, delta, h, n_tab, length, closed, search_idx, search_xy,
    q, state_w, input_w, formation_w, speed, dt, lookahead, nbr_idx, nbr_mask, nbr_p, max_error,
    obs, terms, reward, metrics, terminated, phi_out, eta_out, s_proj,
):  # fmt: skip
    """Observation, stage-cost terms (eq. (10)) and reward, geometric metrics and termination, in place."""
    n_batch, n = pose.shape[0], pose.shape[1]
    n_ahead = lookahead.shape[0]
    n_nbr = nbr_idx.shape[1]
    for b in range(n_batch):
        terminated[b] = False
        for i in range(n):  # geometric projection, tracked from the last step (global at reset)
            s_proj[b, i] = closest(
                table, delta, h, n_tab, length, closed, search_idx, search_xy,
                pose[b, i, 0], pose[b, i, 1], s_proj[b, i], -1.0 if first else PROJECTION_WINDOW,
            )  # fmt: skip
        for i in range(n):
            x, y, th = pose[b, i, 0], pose[b, i, 1], pose[b, i, 2]
            u, v, omega = twist[b, i, 0], twist[b, i, 1], twist[b, i, 2]
            qi = q[i]
            xp, yp, thp, kp = lookup(table, delta, h, n_tab, length, closed, s[b, i])
            c, sn = np.cos(thp), np.sin(thp)
            dx = x - (xp - qi * sn)  # eq. (1): reference pose with offset q_i
            dy = y - (yp + qi * c)
            x_e = c * dx + sn * dy  # error in the Serret-Frenet frame of the offset path
            y_e = -sn * dx + c * dy
            u_f = np.sqrt(u * u + v * v)
            phi = th + np.arctan2(v, u)  # direction of motion (the heading when at rest)
            phi_e = wrap_angle(phi - thp)
            theta_e = wrap_angle(th - thp)
            scale = 1.0 - kp * qi  # eq. (4): dl/ds
            u_r = speed * scale  # eq. (2)
            eta = u_f - u_r
            o = obs[b, i]
            o[0], o[1], o[2], o[3], o[4] = x_e, y_e, phi_e, theta_e, eta
            o[5], o[6], o[7], o[8] = u_r, s_dot[b, i], wrap_s(length, closed, s[b, i]) / length, kp
            for k in range(n_ahead):
                o[N_OWN + k] = lookup(table, delta, h, n_tab, length, closed, s[b, i] + lookahead[k])[3]
            # eq. (8): the inputs this step realised, for the R-weighted part of eq. (10)
            if first:
                u1 = u2 = u3 = u4 = 0.0
            else:
                l_dot = s_dot[b, i] * scale
                u1 = u_f * np.cos(phi_e) - l_dot
                u2 = wrap_angle(phi - phi_prev[b, i]) / dt - kp / scale * l_dot  # phi_dot - k(l) l_dot
                u3 = omega - kp * speed  # omega - omega_r, omega_r = k(l) u_r = k_p u_o
                u4 = (eta - eta_prev[b, i]) / dt  # a - u_r_dot
            terms[b, i, 0] = dt * (
                state_w[0] * x_e * x_e + state_w[1] * y_e * y_e + state_w[2] * phi_e * phi_e
                + state_w[3] * theta_e * theta_e + state_w[4] * eta * eta
            )  # fmt: skip
            terms[b, i, 1] = dt * (
                input_w[0] * u1 * u1 + input_w[1] * u2 * u2 + input_w[2] * u3 * u3 + input_w[3] * u4 * u4
            )
            # neighbours: virtual-vehicle formation error e_ij = s_i - s_j + p_ij, their s_dot, relative position
            ct, st = np.cos(th), np.sin(th)
            form_cost = 0.0
            form_metric = 0.0
            for k in range(n_nbr):
                base = N_OWN + n_ahead + N_SLOT * k
                if nbr_mask[i, k] == 0.0:
                    for f in range(N_SLOT):
                        o[base + f] = 0.0
                    continue
                j = nbr_idx[i, k]
                e = wrap_ds(length, closed, s[b, i] - s[b, j] + nbr_p[i, k])
                form_cost += e * e
                rx, ry = pose[b, j, 0] - x, pose[b, j, 1] - y
                o[base], o[base + 1], o[base + 2] = 1.0, e, s_dot[b, j]
                o[base + 3], o[base + 4] = ct * rx + st * ry, -st * rx + ct * ry
                ep = abs(wrap_ds(length, closed, s_proj[b, i] - s_proj[b, j] + nbr_p[i, k]))
                form_metric = max(form_metric, ep)
            terms[b, i, 2] = dt * formation_w * form_cost
            reward[b, i] = -(terms[b, i, 0] + terms[b, i, 1] + terms[b, i, 2])
            # metrics from geometry alone: the robot projected onto the path
            xq, yq, thq, kq = lookup(table, delta, h, n_tab, length, closed, s_proj[b, i])
            lateral = -np.sin(thq) * (x - xq) + np.cos(thq) * (y - yq)
            metrics[b, i, 0] = form_metric
            metrics[b, i, 1] = abs(lateral - qi)
            metrics[b, i, 2] = abs(wrap_angle(th - thq))
            metrics[b, i, 3] = abs(u_f - speed * (1.0 - kq * qi))
            metrics[b, i, 4] = u_f
            phi_out[b, i] = phi
            eta_out[b, i] = eta
            if dx * dx + dy * dy > max_error * max_error:
                terminated[b] = True


@jit
def step(
    actions, twist_per_action, wheel_limit, s_dot_scale, wheels,
    pose, twist, s, s_dot, phi_prev, eta_prev,
    table, delta, h, n_tab, length, closed, search_idx, search_xy,
    q, state_w, input_w, formation_w, speed, dt, lookahead, nbr_idx, nbr_mask, nbr_p, max_error,
    obs, terms, reward, metrics, terminated, phi_out, eta_out, s_proj,
):  # fmt: skip
    """:func:`advance` then :func:`observe`, in one call (one dispatch from Python per step)."""
    advance(pose, twist, wheels, s, s_dot, actions, twist_per_action, wheel_limit, s_dot_scale, dt, length, closed)
    observe(
        pose, twist, s, s_dot, phi_prev, eta_prev, False,
        table, delta, h, n_tab, length, closed, search_idx, search_xy,
        q, state_w, input_w, formation_w, speed, dt, lookahead, nbr_idx, nbr_mask, nbr_p, max_error,
        obs, terms, reward, metrics, terminated, phi_out, eta_out, s_proj,
    )  # fmt: skip
