"""A simple decentralised feedback policy: the paper's terminal controller plus lateral correction.

Each robot reads only its own observation (error state and its neighbours' formation errors):

- virtual vehicle (formation consensus): ``s_dot = u_o - k_f sum_j e_ij + k_s x_e``;
- speed along the offset path: ``l_dot = s_dot (1 - k_p q) - k_x x_e`` (chase the virtual vehicle);
- direction of motion: ``phi_e -> -atan(k_y y_e)`` (steer onto the offset path);
- heading: ``omega = k_p s_dot - k_theta theta_e`` (the paper's ``u_3 = -k_3 theta_e``, Sec. III-A).

The body twist goes through eq. (6) and is scaled down uniformly if a wheel would pass its limit.
"""

from __future__ import annotations

import math
from dataclasses import astuple, dataclass
from typing import Any

import numpy as np

from controllers.base import env_config
from formation_env.core.model.kinematics import WheelGeometry
from formation_env.core.model.layout import KAPPA, THETA_E, X_E, Y_E, ObservationLayout
from formation_env.core.runtime.jit import kernel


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
        self._own = np.array([X_E, Y_E, THETA_E, KAPPA], dtype=np.int64)
        self._slots = np.stack([layout.slot_field("mask"), layout.slot_field("formation_error")]).astype(np.int64)
        self._gains = np.array(astuple(self.gains), dtype=np.float64)
        self._limits = np.array([cfg.speed, cfg.virtual_speed_limit, cfg.wheel_speed_limit], dtype=np.float64)
        self._matrix = self.geometry.matrix
        self._index = {a: i for i, a in enumerate(self.agents)}
        self._dim = layout.dim
        self.actions(np.zeros((cfg.n_robots, layout.dim)))  # compiled (or loaded) here, not in the first act

    def reset(self, seed: int | None = None) -> None:
        """Stateless: nothing to reset (kept for the policy interface)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        agents = [a for a in self.agents if a in observations]
        if not agents:
            return {}
        return dict(zip(agents, self.actions(np.array([observations[a] for a in agents]), agents)))

    def actions(self, obs: np.ndarray, agents: list[str] | None = None) -> np.ndarray:
        """``(K, dim)`` observations of ``agents`` (default: every robot, in order) -> ``(K, 4)`` actions.

        Raises:
            ValueError: ``obs`` is not one observation of the env's layout per agent.
        """
        obs = np.ascontiguousarray(obs, dtype=np.float64)
        every = agents is None or list(agents) == self.agents
        q = self.q if every else self.q[[self._index[a] for a in agents]]
        if obs.ndim != 2 or obs.shape != (len(q), self._dim):
            raise ValueError(
                f"obs: expected shape ({len(q)}, {self._dim}) (one observation per agent), got {obs.shape}"
            )
        out = np.empty((obs.shape[0], 4), dtype=np.float32)
        _feedback(obs, q, self._own, self._slots, self._gains, self._limits, self._matrix, out)
        return out


# One compiled loop over the robots: the law is a few dozen scalar operations per robot, where numpy's
# per-call overhead on arrays of 3-8 entries made it cost about 70 us per team action (about 2 us here).
@kernel
def _feedback(obs, q, own, slots, gains, limits, matrix, out):
    k_formation, k_virtual, k_along, k_lateral, k_heading = gains[0], gains[1], gains[2], gains[3], gains[4]
    speed, s_dot_max, wheel_limit = limits[0], limits[1], limits[2]
    for r in range(obs.shape[0]):
        x_e, y_e, theta_e, kappa = obs[r, own[0]], obs[r, own[1]], obs[r, own[2]], obs[r, own[3]]
        e_sum = 0.0
        for j in range(slots.shape[1]):
            e_sum += obs[r, slots[0, j]] * obs[r, slots[1, j]]
        s_dot = min(max(speed - k_formation * e_sum + k_virtual * x_e, 0.0), s_dot_max)
        along = max(s_dot * (1.0 - kappa * q[r]) - k_along * x_e, 0.0)
        beta = -math.atan(k_lateral * y_e) - theta_e  # direction of motion in the body frame
        u, v, omega = along * math.cos(beta), along * math.sin(beta), kappa * s_dot - k_heading * theta_e
        # eq. (6), then WheelGeometry.saturate: the wheel speeds scaled down uniformly past the limit
        w0 = matrix[0, 0] * u + matrix[0, 1] * v + matrix[0, 2] * omega
        w1 = matrix[1, 0] * u + matrix[1, 1] * v + matrix[1, 2] * omega
        w2 = matrix[2, 0] * u + matrix[2, 1] * v + matrix[2, 2] * omega
        scale = min(1.0, wheel_limit / max(abs(w0), abs(w1), abs(w2), 1e-12)) / wheel_limit
        out[r, 0], out[r, 1], out[r, 2] = w0 * scale, w1 * scale, w2 * scale
        out[r, 3] = 2.0 * s_dot / s_dot_max - 1.0
