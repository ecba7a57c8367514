"""Compiled reward: the stage cost of eq. (10) as its named terms, then their sum, negated.

Eq. (10): ``L_i = ||x_e||_Q^2 + ||u||_R^2 + W sum_j e_ij^2``, over the error state ``x_e = (x_e, y_e,
phi_e, theta_e, eta)`` (:func:`~formation_env.core.kernels.error_state.error_state`), the inputs
``u = (u_1 .. u_4)`` a step realised (:func:`~formation_env.core.kernels.error_state.realised_inputs`)
and the spacing errors ``e_ij`` to the neighbours on the virtual vehicles
(:func:`~formation_env.core.kernels.error_state.spacing_error`). Each term, taken over one period
(``L_i dt``), is one function here and one entry of the reward terms (``TERM_STATE``,
``TERM_INPUT``, ``TERM_FORMATION`` of :mod:`formation_env.core.model.layout`, the infos'
``reward/state``, ``reward/input``, ``reward/formation``); the reward is ``-L_i dt``, their sum
negated. The weights ``Q``, ``R`` and ``W`` are the config's ``state_weights``, ``input_weights``
and ``formation_weight``.
"""

from __future__ import annotations

import numpy as np

from formation_env.core.kernels.error_state import spacing_error
from formation_env.core.kernels.physics import State
from formation_env.core.kernels.task import Task
from formation_env.core.model.layout import TERM_FORMATION, TERM_INPUT, TERM_STATE
from formation_env.core.model.path_tables import PathTables
from formation_env.core.runtime.jit import helper, inline

__all__ = ["formation_term", "input_term", "quadratic", "state_term", "write_reward"]


@helper
def quadratic(w, a0, a1, a2, a3, a4):
    """``sum_k w_k a_k^2`` over up to five terms (pad ``w`` and ``a`` with zeros)."""
    total = w[0] * a0 * a0 + w[1] * a1 * a1 + w[2] * a2 * a2 + w[3] * a3 * a3
    return total + (w[4] * a4 * a4 if w.shape[0] > 4 else 0.0)


@helper
def state_term(task: Task, x_e, y_e, phi_e, theta_e, eta) -> float:
    """``||x_e||_Q^2 dt``: the error state weighted by ``diag Q``."""
    return task.dt * quadratic(task.state_w, x_e, y_e, phi_e, theta_e, eta)


@helper
def input_term(task: Task, u1, u2, u3, u4) -> float:
    """``||u||_R^2 dt``: the realised inputs weighted by ``diag R``."""
    return task.dt * quadratic(task.input_w, u1, u2, u3, u4, 0.0)


@helper
def formation_term(state: State, path: PathTables, task: Task, b: int, i: int) -> float:
    """``W sum_j e_ij^2 dt`` over robot ``i``'s neighbours, ``e_ij`` on the virtual vehicles."""
    cost = 0.0
    for k in range(task.nbr_idx.shape[1]):
        if task.nbr_mask[i, k] != 0.0:
            e = spacing_error(path, task, state.s, b, i, k)
            cost += e * e
    return task.dt * task.formation_w * cost


@inline  # into observe_copy, its one caller (see step.py)
def write_reward(
    state: State,
    path: PathTables,
    task: Task,
    b: int,
    i: int,
    terms: np.ndarray,
    reward: np.ndarray,
    x_e,
    y_e,
    phi_e,
    theta_e,
    eta,
    u1,
    u2,
    u3,
    u4,
) -> None:
    """Robot ``i``'s terms of eq. (10) into ``terms[b, i]`` and its reward ``-L_i dt`` into ``reward[b, i]``."""
    term_state = state_term(task, x_e, y_e, phi_e, theta_e, eta)
    term_input = input_term(task, u1, u2, u3, u4)
    term_formation = formation_term(state, path, task, b, i)
    terms[b, i, TERM_STATE], terms[b, i, TERM_INPUT], terms[b, i, TERM_FORMATION] = (
        term_state,
        term_input,
        term_formation,
    )
    reward[b, i] = -(term_state + term_input + term_formation)
