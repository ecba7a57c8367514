"""Compiled observation of a robot: its error state and motion, the path ahead, its neighbours' slots.

Written in place into ``obs[b, i]`` in the layout of :mod:`formation_env.core.model.layout`
(``x_e y_e phi_e theta_e eta u_r s_dot progress kappa | kappa ahead | neighbour slots``); the errors
come from :mod:`formation_env.core.kernels.error_state`.
"""

from __future__ import annotations

import numpy as np

from formation_env.core.kernels.error_state import spacing_error
from formation_env.core.kernels.physics import State
from formation_env.core.kernels.task import Task
from formation_env.core.model.layout import (
    ETA,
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
    THETA_E,
    U_R,
    X_E,
    Y_E,
)
from formation_env.core.model.path_tables import PathTables, lookup, wrap_s
from formation_env.core.runtime.jit import helper, inline

__all__ = ["neighbour_slots", "write_observation"]


@inline  # into observe_copy, its one caller (see step.py)
def write_observation(
    state: State, path: PathTables, task: Task, b: int, i: int, obs: np.ndarray, x_e, y_e, phi_e, theta_e, eta, u_r, kp
) -> None:
    """Robot ``i``'s observation into ``obs[b, i]``: the error state of eq. (7)-(9) (``x_e`` .. ``eta``),
    the reference speed ``u_r`` of eq. (2), the curvature ``kp`` at its virtual vehicle, the progress,
    the curvature preview, then the neighbour slots.

    Written element by element, never through a view such as ``obs[b, i]``: a view takes a reference
    to its array (an atomic count), which threads stepping different copies would contend for.
    """
    obs[b, i, X_E], obs[b, i, Y_E], obs[b, i, PHI_E], obs[b, i, THETA_E], obs[b, i, ETA] = x_e, y_e, phi_e, theta_e, eta
    obs[b, i, U_R], obs[b, i, S_DOT], obs[b, i, KAPPA] = u_r, state.s_dot[b, i], kp
    obs[b, i, PROGRESS] = wrap_s(path.length, path.closed, state.s[b, i]) / path.length
    n_ahead = task.lookahead.shape[0]
    for k in range(n_ahead):
        obs[b, i, N_OWN + k] = lookup(path, state.s[b, i] + task.lookahead[k])[3]
    neighbour_slots(state, path, task, b, i, obs, N_OWN + n_ahead)


@helper
def neighbour_slots(state: State, path: PathTables, task: Task, b: int, i: int, obs: np.ndarray, base: int) -> None:
    """Robot ``i``'s neighbour slots into ``obs[b, i]`` from ``base`` on: per slot the mask, ``e_ij`` on the
    virtual vehicles (eq. (10)), the neighbour's ``s_dot`` and its position in robot ``i``'s body frame
    (all zero where the slot is padding)."""
    pose = state.pose
    ct, st = np.cos(pose[b, i, 2]), np.sin(pose[b, i, 2])
    for k in range(task.nbr_idx.shape[1]):
        at = base + N_SLOT * k
        if task.nbr_mask[i, k] == 0.0:
            for f in range(N_SLOT):
                obs[b, i, at + f] = 0.0
            continue
        j = task.nbr_idx[i, k]
        rx, ry = pose[b, j, 0] - pose[b, i, 0], pose[b, j, 1] - pose[b, i, 1]
        obs[b, i, at + SLOT_MASK] = 1.0
        obs[b, i, at + SLOT_ERROR] = spacing_error(
            path.length, path.closed, state.s[b, i], state.s[b, j], task.nbr_p[i, k]
        )
        obs[b, i, at + SLOT_S_DOT] = state.s_dot[b, j]
        obs[b, i, at + SLOT_REL_X] = ct * rx + st * ry  # in robot i's body frame
        obs[b, i, at + SLOT_REL_Y] = -st * rx + ct * ry
