"""Compiled steps of one robot's update, around its solve: measurement, warm start, parameters, solver
inputs and read-back, and the plan's action.

On the few numbers of problem (11) at horizon 3 (a 46-entry decision vector, a 26-entry parameter
vector) numpy's per-call overhead (0.3-1 us per slice, fancy index, concatenate or ufunc, dozens
per robot and update) cost as much as the solve itself. Each function here is one compiled pass
(``formation_env.core.runtime.jit.jit``, numba, cached on disk) with the same arithmetic as the numpy code
it replaced, in the same order, so the controller's numbers do not change. Shapes are checked
(a wrong one raises ``ValueError``): the loops index without bounds checks.

The policy (:mod:`controllers.nmpc.policy`, :mod:`controllers.nmpc.actions`) and the problem
(:mod:`controllers.nmpc.problem`) call them; :func:`compile_kernels` compiles (or loads) them before
a timed loop.
"""

from __future__ import annotations

import math

import numpy as np

from controllers.nmpc.model import NU, NX, THETA_E, X_E, Y_E, S
from formation_env.core.model.kinematics import twist_between
from formation_env.core.model.path_tables import PathTables, lookup, wrap_ds
from formation_env.core.runtime.jit import jit

CURVATURE_STEP = 1e-3  # [m] central difference of the curvature's slope dk/ds
EMPTY = np.zeros(0)  # "no multipliers" for write_inputs


@jit
def measure(obs: np.ndarray, progress: int, length: float, out: np.ndarray) -> bool:
    """``out = (x_e, y_e, phi_e, theta_e, eta, s)`` from an observation (its first five entries and
    ``obs[progress] * length``); True if every entry is finite."""
    if obs.ndim != 1 or obs.shape[0] <= max(progress, 4) or out.shape[0] != NX:
        raise ValueError("measure: observation too short")
    finite = True
    for i in range(NX - 1):
        out[i] = np.float64(obs[i])
        finite &= math.isfinite(out[i])
    out[S] = np.float64(obs[progress]) * length
    return finite and math.isfinite(out[S])


@jit
def shift_plan(
    plan_z: np.ndarray,
    plan_u: np.ndarray,
    tail_z: np.ndarray,
    tail_u: np.ndarray,
    z0: np.ndarray,
    z: np.ndarray,
    u: np.ndarray,
) -> None:
    """The warm start into ``z`` (NX, H+1) and ``u`` (NU, H): ``plan`` shifted by ``m = tail_u.shape[1]``
    periods, extended by the ``m`` steps of ``tail`` (its nodes from 1 on), moved next to the
    measurement ``z0`` in ``s`` (on a closed path a whole lap where the measured ``s`` has wrapped)
    and starting at ``z0``."""
    n1, m = plan_z.shape[1], tail_u.shape[1]
    H = n1 - 1
    if not (0 < m < n1 and plan_z.shape[0] == NX and plan_u.shape == (NU, H) and tail_z.shape == (NX, m + 1)):
        raise ValueError("shift_plan: shapes of the plan and its tail do not fit")
    if tail_u.shape[0] != NU or z0.shape[0] != NX or z.shape != plan_z.shape or u.shape != plan_u.shape:
        raise ValueError("shift_plan: shapes of the tail's inputs, the measurement or the output do not fit")
    for i in range(NX):
        for k in range(n1 - m):
            z[i, k] = plan_z[i, k + m]
        for k in range(m):
            z[i, n1 - m + k] = tail_z[i, k + 1]
    for i in range(NU):
        for k in range(H - m):
            u[i, k] = plan_u[i, k + m]
        for k in range(m):
            u[i, H - m + k] = tail_u[i, k]
    d = z0[S] - z[S, 0]
    for k in range(n1):
        z[S, k] += d
    for i in range(NX):
        z[i, 0] = z0[i]


@jit
def kappa_lin(s: np.ndarray, out: np.ndarray, *tables) -> None:
    """``out[:, k] = (k_bar, dk/ds, s_bar)`` of the path's curvature at ``s[k]`` (central difference)."""
    if out.shape != (3, s.shape[0]):
        raise ValueError("kappa_lin: out must be shaped (3, len(s))")
    path = PathTables(*tables)
    h = CURVATURE_STEP
    for k in range(s.shape[0]):
        out[0, k] = lookup(path, s[k])[3]
        out[1, k] = (lookup(path, s[k] + h)[3] - lookup(path, s[k] - h)[3]) / (2 * h)
        out[2, k] = s[k]


@jit
def pack_parameters(
    q: float,
    u_o: float,
    s_guess: np.ndarray,
    s_own: np.ndarray,
    unwrap_own: bool,
    mask: np.ndarray,
    p_ij: np.ndarray,
    s_nb: np.ndarray,
    s_ref: float,
    out: np.ndarray,
    *tables,
) -> None:
    """Problem (11)'s parameter vector into ``out``, in :class:`~controllers.nmpc.problem.ParameterLayout`'s
    order (column-major): ``q``, ``u_o``, the curvature linearised about ``s_guess`` (the warm start's
    arc lengths), ``s_own`` (unwrapped next to ``s_ref`` if ``unwrap_own``), the slots' ``mask`` and
    ``p_ij``, and the neighbours' trajectories ``s_nb`` (one row of H + 1 per slot). Slots with
    ``mask`` 0 get ``p_ij`` and ``s_nb`` 0 (whatever the arrays hold there); the others' ``s_nb`` is
    unwrapped next to ``s_ref`` (on an open path unwrapping changes nothing).

    A trajectory is unwrapped point by point (:func:`unwrap_into`): its first point next to ``s_ref``,
    each later one next to the one before, so that a horizon longer than half a lap stays one
    continuous run of arc lengths (a step is at most a tenth of the path, the config's rule)."""
    n1, d = s_guess.shape[0], mask.shape[0]
    size = 2 + 4 * n1 + 2 * d + n1 * d
    if s_own.shape[0] != n1 or p_ij.shape[0] != d or s_nb.shape != (d, n1) or out.shape[0] != size:
        raise ValueError("pack_parameters: shapes do not fit the layout")
    path = PathTables(*tables)
    length, closed, h = path.length, path.closed, CURVATURE_STEP
    out[0], out[1] = q, u_o
    for k in range(n1):
        s = s_guess[k]
        out[2 + 3 * k] = lookup(path, s)[3]
        out[3 + 3 * k] = (lookup(path, s + h)[3] - lookup(path, s - h)[3]) / (2 * h)
        out[4 + 3 * k] = s
    o = 2 + 3 * n1
    unwrap_into(s_own, s_ref, length, closed and unwrap_own, out, o)
    o += n1
    for j in range(d):
        used = mask[j] == 1.0
        out[o + j] = mask[j]
        out[o + d + j] = p_ij[j] if used else 0.0
        if used:
            unwrap_into(s_nb[j], s_ref, length, closed, out, o + 2 * d + j * n1)
        else:
            out[o + 2 * d + j * n1 : o + 2 * d + (j + 1) * n1] = 0.0


@jit
def unwrap_into(s: np.ndarray, s_ref: float, length: float, closed: bool, out: np.ndarray, at: int) -> None:
    """``s`` into ``out[at:at + len(s)]``; on a closed path unwrapped: ``s[0]`` next to ``s_ref``, each
    later point next to the one before (within half a lap of it)."""
    prev = s_ref
    for k in range(s.shape[0]):
        prev = prev + wrap_ds(length, True, s[k] - prev) if closed else s[k]
        out[at + k] = prev


@jit
def write_inputs(
    z0: np.ndarray,
    params: np.ndarray,
    guess_z: np.ndarray,
    guess_u: np.ndarray,
    compatibility: float,
    lam_x: np.ndarray,
    lam_g: np.ndarray,
    compat_rows: np.ndarray,
    w0: np.ndarray,
    p: np.ndarray,
    lbx: np.ndarray,
    ubx: np.ndarray,
    lbg: np.ndarray,
    ubg: np.ndarray,
    lam_x0: np.ndarray,
    lam_g0: np.ndarray,
) -> None:
    """The solvers' input arrays for one solve: node 0 fixed at ``z0``, the compatibility rows'
    bounds ``+-compatibility``, the warm start (stage-wise ``z_0, u_0, z_1, ..., z_H``) with node 0 at
    ``z0``, the parameters, and the multipliers (zeros if ``lam_x`` is empty)."""
    n1 = guess_z.shape[1]
    stride = NX + NU
    if z0.shape[0] != NX or guess_z.shape[0] != NX or guess_u.shape != (NU, n1 - 1) or w0.shape[0] != stride * n1 - NU:
        raise ValueError("write_inputs: shapes of the measurement or the warm start do not fit")
    if params.shape != p.shape or (lam_x.shape[0] > 0 and (lam_x.shape != lam_x0.shape or lam_g.shape != lam_g0.shape)):
        raise ValueError("write_inputs: shapes of the parameters or the multipliers do not fit")
    for i in range(NX):
        lbx[i] = z0[i]
        ubx[i] = z0[i]
    for r in compat_rows:
        lbg[r] = -compatibility
        ubg[r] = compatibility
    for k in range(n1):
        for i in range(NX):
            w0[k * stride + i] = guess_z[i, k]
        if k < n1 - 1:
            for i in range(NU):
                w0[k * stride + NX + i] = guess_u[i, k]
    for i in range(NX):
        w0[i] = z0[i]
    # element by element: an array-to-array slice copy compiles numba's shape-mismatch error, its
    # formatting included (~1 s of the first run's compilation); the shapes are checked above
    for i in range(p.shape[0]):
        p[i] = params[i]
    if lam_x.shape[0] > 0:
        for i in range(lam_x0.shape[0]):
            lam_x0[i] = lam_x[i]
        for i in range(lam_g0.shape[0]):
            lam_g0[i] = lam_g[i]
    else:
        lam_x0[:] = 0.0
        lam_g0[:] = 0.0


@jit
def read_solution(
    x: np.ndarray,
    lam_x: np.ndarray,
    lam_g: np.ndarray,
    z_beyond: np.ndarray,
    u_beyond: np.ndarray,
    w: np.ndarray,
    z: np.ndarray,
    u: np.ndarray,
    lx: np.ndarray,
    lg: np.ndarray,
    tail_z: np.ndarray,
    tail_u: np.ndarray,
) -> bool:
    """Copy the solver's outputs (the next solve overwrites them) into ``w``, ``lx``, ``lg``, read
    ``z`` (NX, H+1) and ``u`` (NU, H) stage-wise from ``w``, and the tail: the terminal controller's
    step ``u_beyond`` from node H (``tail_u`` (NU, 1)) to ``z_beyond`` (``tail_z`` (NX, 2)). Returns
    whether every entry of ``w`` and the multipliers is finite."""
    stride = NX + NU
    n1 = z.shape[1]
    if x.shape[0] != stride * n1 - NU or w.shape != x.shape or z.shape[0] != NX or u.shape != (NU, n1 - 1):
        raise ValueError("read_solution: shapes of the decision vector and the plan do not fit")
    if lx.shape != lam_x.shape or lg.shape != lam_g.shape or tail_z.shape != (NX, 2) or tail_u.shape != (NU, 1):
        raise ValueError("read_solution: shapes of the multipliers or the tail do not fit")
    if z_beyond.shape[0] != NX or u_beyond.shape[0] != NU:
        raise ValueError("read_solution: shapes of the terminal controller's step do not fit")
    finite = True
    for i in range(x.shape[0]):
        w[i] = x[i]
        finite &= math.isfinite(x[i])
    for i in range(lam_x.shape[0]):
        lx[i] = lam_x[i]
        finite &= math.isfinite(lam_x[i])
    for i in range(lam_g.shape[0]):
        lg[i] = lam_g[i]
        finite &= math.isfinite(lam_g[i])
    for k in range(n1):
        for i in range(NX):
            z[i, k] = w[k * stride + i]
        if k < n1 - 1:
            for i in range(NU):
                u[i, k] = w[k * stride + NX + i]
    for i in range(NX):
        tail_z[i, 0] = z[i, n1 - 1]
        tail_z[i, 1] = z_beyond[i]
    for j in range(NU):
        tail_u[j, 0] = u_beyond[j]
    return finite


@jit
def plan_action(
    z: np.ndarray,
    q: float,
    dt: float,
    wheel_matrix: np.ndarray,
    wheel_limit: float,
    virtual_speed_limit: float,
    out: np.ndarray,
    *tables,
) -> int:
    """The env's action (into ``out``, float32, 4 entries in ``[-1, 1]``) that carries the robot from node
    0 to node 1 of the plan ``z``: the constant wheel speeds of the SE(2) logarithm between the two
    poses (eq. (6)), scaled down uniformly if one exceeds ``wheel_limit``, and the virtual vehicle's
    speed over the interval. Returns 1 if the wheels were saturated, 0 if not, -1 (``out`` unusable)
    if a wheel speed or the virtual vehicle's speed is not finite."""
    if z.shape[0] != NX or z.shape[1] < 2 or wheel_matrix.shape != (3, 3) or out.shape[0] != 4:
        raise ValueError("plan_action: shapes do not fit")
    path = PathTables(*tables)
    x_0, y_0, th_0, _ = lookup(path, z[S, 0])
    x_1, y_1, th_1, _ = lookup(path, z[S, 1])
    pose0 = _pose(z[X_E, 0], z[Y_E, 0], z[THETA_E, 0], x_0, y_0, th_0, q)
    pose1 = _pose(z[X_E, 1], z[Y_E, 1], z[THETA_E, 1], x_1, y_1, th_1, q)
    tu, tv, tw = twist_between(pose0[0], pose0[1], pose0[2], pose1[0], pose1[1], pose1[2], dt)
    wheels = np.empty(3)
    peak = 0.0
    for k in range(3):
        wheels[k] = wheel_matrix[k, 0] * tu + wheel_matrix[k, 1] * tv + wheel_matrix[k, 2] * tw
        if not math.isfinite(wheels[k]):
            return -1
        peak = max(peak, abs(wheels[k]))
    s_dot = (z[S, 1] - z[S, 0]) / dt
    if not math.isfinite(s_dot):
        return -1
    saturated = peak > wheel_limit
    if saturated:  # as WheelGeometry.saturate: the motion's direction kept
        scale = min(1.0, wheel_limit / max(peak, 1e-12))
        for k in range(3):
            wheels[k] = wheels[k] * scale
    for k in range(3):
        out[k] = min(1.0, max(-1.0, wheels[k] / wheel_limit))
    out[3] = min(1.0, max(-1.0, 2.0 * s_dot / virtual_speed_limit - 1.0))
    return 1 if saturated else 0


@jit
def _pose(x_e: float, y_e: float, theta_e: float, x_p: float, y_p: float, th_p: float, q: float):
    """World pose of a robot with errors ``(x_e, y_e, theta_e)`` whose virtual vehicle is at
    ``(x_p, y_p, th_p)`` on the path, eq. (1) and (7)."""
    c, s = math.cos(th_p), math.sin(th_p)
    x_r, y_r = x_p - q * s, y_p + q * c
    return x_r + c * x_e - s * y_e, y_r + s * x_e + c * y_e, th_p + theta_e


def compile_kernels(tables: tuple | None = None) -> None:
    """Compile (or load from numba's disk cache) every kernel here for the argument types the
    controller passes; those that read the path only with its ``tables``
    (:attr:`formation_env.core.model.reference_paths.Path.tables`), the solver's own (``write_inputs``,
    ``read_solution``: all a worker process needs) always."""
    n1, d = 2, 3  # any sizes (of the types the controller passes)
    z, u = np.zeros((NX, n1)), np.zeros((NU, 1))
    out = np.zeros(2 + 4 * n1 + 2 * d + n1 * d)
    w = np.zeros((NX + NU) * n1 - NU)
    rows, g = np.zeros(1, dtype=np.int64), np.zeros(3)
    args = (np.zeros(NX), out, z, np.zeros((NU, 1)), 0.0, EMPTY, EMPTY, rows, w, out.copy(), w.copy(), w.copy())
    write_inputs(*args, g, g.copy(), w.copy(), g.copy())
    outputs = (w.copy(), z.copy(), u.copy(), w.copy(), g.copy(), np.zeros((NX, 2)), np.zeros((NU, 1)))
    read_solution(w, w, g, np.zeros(NX), np.zeros(NU), *outputs)
    if tables is None:
        return
    measure(np.zeros(9, dtype=np.float32), 7, 1.0, np.zeros(NX))
    shift_plan(z, u, np.zeros((NX, 2)), u.copy(), np.zeros(NX), z.copy(), u.copy())
    kappa_lin(np.zeros(n1), np.zeros((3, n1)), *tables)
    pack_parameters(
        0.0, 0.0, np.zeros(n1), np.zeros(n1), True, np.ones(d), np.zeros(d), np.zeros((d, n1)), 0.0, out, *tables
    )
    plan_action(z, 0.0, 0.1, np.eye(3), 1.0, 1.0, np.zeros(4, dtype=np.float32), *tables)
