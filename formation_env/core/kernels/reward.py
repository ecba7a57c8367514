"""Compiled reward: the stage cost of eq. (10) as its named terms, then their sum, negated.

Eq. (10): ``L_i = ||x_e||_Q^2 + ||u||_R^2 + W sum_j e_ij^2``, over the error state ``x_e = (x_e, y_e,
phi_e, theta_e, eta)`` (:func:`~formation_env.core.kernels.error_state.error_state`), the inputs
``u = (u_1 .. u_4)`` a step realised (:func:`~formation_env.core.kernels.error_state.realised_inputs`)
and the spacing errors ``e_ij`` to the neighbours on the virtual vehicles
(:func:`~formation_env.core.kernels.error_state.spacing_errors`). Each term, taken over one period
(``L_i dt``), is one named line of :func:`write_reward` and one entry of the reward terms (``TERM_STATE``,
``TERM_INPUT``, ``TERM_FORMATION`` of :mod:`formation_env.core.model.layout`, the infos'
``reward/state``, ``reward/input``, ``reward/formation``); the reward is ``-L_i dt``, their sum
negated. The weights ``Q``, ``R`` and ``W`` are the config's ``state_weights``, ``input_weights``
and ``formation_weight``.
"""

from __future__ import annotations

import numpy as np

from formation_env.core.kernels.task import Task
from formation_env.core.model.layout import TERM_FORMATION, TERM_INPUT, TERM_STATE
from formation_env.core.runtime.jit import helper, inline

__all__ = ["quadratic", "write_reward"]


@helper
def quadratic(w, a0, a1, a2, a3, a4):
    """``sum_k w_k a_k^2`` over up to five terms (pad ``w`` and ``a`` with zeros)."""
    total = w[0] * a0 * a0 + w[1] * a1 * a1 + w[2] * a2 * a2 + w[3] * a3 * a3
    return total + (w[4] * a4 * a4 if w.shape[0] > 4 else 0.0)


@inline  # into observe_copy, its one caller (see step.py)
def write_reward(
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
    spacing_sq,
) -> None:
    """Robot ``i``'s terms of eq. (10) into ``terms[b, i]`` and its reward ``-L_i dt`` into ``reward[b, i]``.

    ``spacing_sq``: ``sum_j e_ij^2`` on the virtual vehicles (:func:`~formation_env.core.kernels.error_state.spacing_errors`).
    """
    term_state = task.dt * quadratic(task.state_w, x_e, y_e, phi_e, theta_e, eta)  # ||x_e||_Q^2 dt
    term_input = task.dt * quadratic(task.input_w, u1, u2, u3, u4, 0.0)  # ||u||_R^2 dt
    term_formation = task.dt * task.formation_w * spacing_sq  # W sum_j e_ij^2 dt
    terms[b, i, TERM_STATE], terms[b, i, TERM_INPUT], terms[b, i, TERM_FORMATION] = (
        term_state,
        term_input,
        term_formation,
    )
    reward[b, i] = -(term_state + term_input + term_formation)
