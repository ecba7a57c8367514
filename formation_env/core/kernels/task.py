"""The task's constants and a step's outputs, as the kernels take them (named tuples of arrays).

:class:`Task` holds one scenario's constants of the task (offsets, the weights of eq. (10), the
speed, the preview, the neighbour table, the termination distance); :class:`Outputs` the arrays a
step writes in place. The kernels that read them: :mod:`~formation_env.core.kernels.error_state`
(eq. (7)-(9)), :mod:`~formation_env.core.kernels.observation`, :mod:`~formation_env.core.kernels.reward`
(eq. (10)), :mod:`~formation_env.core.kernels.metrics`, composed per copy by
:func:`formation_env.core.kernels.step.observe_copy`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Outputs", "Task"]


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
