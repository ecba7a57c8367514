"""The discrete action set of ``action_type="discrete"``: one table of continuous actions, row ``k`` for action ``k``.

Action ``k`` in ``[0, N_ACTIONS)`` (153) combines a body-frame motion ``m``, a turn ``r`` and a
virtual-vehicle speed ``c``: ``k = 9 m + 3 r + c``.

| part | index | value |
|---|---|---|
| motion ``m`` (17) | 0 | stop: ``u = v = 0`` |
| | ``1 + 8 j + d`` | direction ``45 d`` degrees in the body frame (0 forward, 90 left, 180 back, 270 right) at speed ``(0.5, 1.5)[j] u_o``: ``(u, v) = speed (cos, sin)`` |
| turn ``r`` (3) | 0, 1, 2 | ``omega = (-1, 0, +1)[r] omega_o``, ``omega_o = u_o / (2 L_w)`` (a turn in place at ``omega_o`` drives every wheel at ``u_o / 2``; 1 rad/s by default) |
| virtual speed ``c`` (3) | 0, 1, 2 | ``s_dot = (0.5, 1, 1.5)[c] u_o``, at most ``s_dot_max`` |

``u_o`` is the config's ``speed``, ``L_w`` its ``wheel_base``. The body twist ``(u, v, omega)``
becomes wheel speeds through eq. (6) (:attr:`formation_env.core.model.kinematics.WheelGeometry.matrix`),
scaled down uniformly where one would pass ``wheel_speed_limit`` (the motion keeps its direction;
never at the defaults, whose fastest entry needs 0.8 m/s of the 1.9 m/s limit); the table holds the
continuous action of that command: ``(nu_1, nu_2, nu_3) / wheel_speed_limit`` and
``2 s_dot / s_dot_max - 1``, which the env then steps as it steps any continuous action.

The speeds follow ``u_o``. Alternating among stop and the two motion speeds gives any mean speed up
to ``1.5 u_o``; in the paper's turns an outer robot's reference runs at up to ``1.6 u_o``
(``u_o (1 - k q)``, ``k = 1.5`` 1/m, ``q = -0.4`` m) at ``s_dot = u_o``, so there the team keeps up
by slowing its virtual vehicles (``0.5 u_o``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.core.model.kinematics import WheelGeometry

__all__ = [
    "DIRECTIONS",
    "MOTION_SPEEDS",
    "N_ACTIONS",
    "TURNS",
    "VIRTUAL_SPEEDS",
    "discrete_action_table",
    "discrete_commands",
]

DIRECTIONS = 8  # body-frame directions of motion, 45 degrees apart from straight ahead
MOTION_SPEEDS = (0.5, 1.5)  # times u_o
TURNS = (-1.0, 0.0, 1.0)  # times omega_o = u_o / (2 L_w)
VIRTUAL_SPEEDS = (0.5, 1.0, 1.5)  # times u_o, at most s_dot_max
N_MOTIONS = 1 + DIRECTIONS * len(MOTION_SPEEDS)
N_ACTIONS = N_MOTIONS * len(TURNS) * len(VIRTUAL_SPEEDS)


def discrete_commands(config: Any) -> np.ndarray:
    """``(N_ACTIONS, 4)`` float64: each action's body twist ``(u, v, omega)`` [m/s, m/s, rad/s] and ``s_dot`` [m/s].

    Before the wheel limit: :func:`discrete_action_table` scales twists whose wheels would pass it.
    """
    u_o = float(config.speed)
    angles = np.arange(DIRECTIONS) * (2.0 * np.pi / DIRECTIONS)
    motions = [(0.0, 0.0)] + [(f * u_o * np.cos(a), f * u_o * np.sin(a)) for f in MOTION_SPEEDS for a in angles]
    omega_o = u_o / (2.0 * float(config.wheel_base))
    s_dots = [min(f * u_o, config.virtual_speed_limit) for f in VIRTUAL_SPEEDS]
    rows = [(u, v, t * omega_o, s_dot) for u, v in motions for t in TURNS for s_dot in s_dots]
    out = np.array(rows, dtype=np.float64)
    out[np.abs(out) < 1e-15] = 0.0  # cos(90 deg) and friends: exact zeros, so that pure motions stay pure
    return out


def discrete_action_table(config: Any) -> np.ndarray:
    """``(N_ACTIONS, 4)`` float64: row ``k`` is the continuous action (in ``[-1, 1]``) that action ``k`` stands for."""
    commands = discrete_commands(config)
    geometry = WheelGeometry(config.wheel_alpha, config.wheel_base, config.wheel_speed_limit)
    wheels = geometry.saturate(geometry.wheels_from_twist(commands[:, :3]))
    table = np.empty_like(commands)
    table[:, :3] = np.clip(wheels / config.wheel_speed_limit, -1.0, 1.0)
    table[:, 3] = np.clip(2.0 * commands[:, 3] / config.virtual_speed_limit - 1.0, -1.0, 1.0)
    table.setflags(write=False)
    return table
