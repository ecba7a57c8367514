"""A simple decentralised feedback policy: the paper's terminal controller plus lateral correction.

Each robot reads only its own observation (error state and its neighbours' formation errors):

- virtual vehicle (formation consensus): ``s_dot = u_o - k_f sum_j e_ij + k_s x_e``;
- speed along the offset path: ``l_dot = s_dot (1 - k_p q) - k_x x_e`` (chase the virtual vehicle);
- direction of motion: ``phi_e -> -atan(k_y y_e)`` (steer onto the offset path);
- heading: ``omega = k_p s_dot - k_theta theta_e`` (the paper's ``u_3 = -k_3 theta_e``, Sec. III-A).

The body twist goes through eq. (6) and is scaled down uniformly if a wheel would pass its limit.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from controllers.base import env_config
from formation_env.core.model.kinematics import WheelGeometry
from formation_env.core.model.layout import KAPPA, THETA_E, X_E, Y_E, ObservationLayout


@dataclass(frozen=True)
class FeedbackGains:
    k_formation: float = 0.5  # [1/s] consensus gain on sum_j e_ij
    k_virtual: float = 0.3  # [1/s] virtual vehicle waits for / runs after its robot
    k_along: float = 1.0  # [1/s] robot closes along-track error
    k_lateral: float = 2.0  # [1/m] steering angle per metre of lateral error
    k_heading: float = 2.0  # [1/s] heading gain


class FeedbackPolicy:
    """Decentralised feedback controller for :class:`formation_env.FormationParallelEnv`.

    Args:
        env: the env it will drive (its config gives offsets, speeds and wheel geometry).
        gains: controller gains.
    """

    def __init__(self, env: Any, gains: FeedbackGains | None = None):
        cfg = env_config(env)
        self.config = cfg
        self.gains = gains or FeedbackGains()
        self.geometry = WheelGeometry(cfg.wheel_alpha, cfg.wheel_base, cfg.wheel_speed_limit)
        self.agents = [f"robot_{i}" for i in range(cfg.n_robots)]
        self.q = np.asarray(cfg.offsets)
        layout = ObservationLayout.of(cfg.preview, cfg.observation_degree)  # padded slots have mask 0
        self._slot_mask, self._slot_error = layout.slot_field("mask"), layout.slot_field("formation_error")
        self._s_dot_max = cfg.virtual_speed_limit

    def reset(self, seed: int | None = None) -> None:
        """Stateless: nothing to reset (kept for the policy interface)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = [a for a in self.agents if a in observations]
        idx = [self.agents.index(a) for a in agents]
        o = np.asarray([observations[a] for a in agents], dtype=np.float64)
        g, cfg, q = self.gains, self.config, self.q[idx]
        x_e, y_e, theta_e, kappa = o[:, X_E], o[:, Y_E], o[:, THETA_E], o[:, KAPPA]
        e_sum = np.sum(o[:, self._slot_mask] * o[:, self._slot_error], axis=1)
        s_dot = np.clip(cfg.speed - g.k_formation * e_sum + g.k_virtual * x_e, 0.0, self._s_dot_max)
        speed = np.maximum(s_dot * (1.0 - kappa * q) - g.k_along * x_e, 0.0)
        beta = -np.arctan(g.k_lateral * y_e) - theta_e  # direction of motion in the body frame
        omega = kappa * s_dot - g.k_heading * theta_e
        twist = np.stack([speed * np.cos(beta), speed * np.sin(beta), omega], axis=-1)
        wheels = self.geometry.saturate(self.geometry.wheels_from_twist(twist))
        action = np.concatenate(
            [wheels / cfg.wheel_speed_limit, (2.0 * s_dot / self._s_dot_max - 1.0)[:, None]], axis=1
        ).astype(np.float32)
        return dict(zip(agents, action))
