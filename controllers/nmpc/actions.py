"""From a robot's plan to the env's action: the wheel speeds that carry it along its first interval.

A mixin of :class:`controllers.nmpc.policy.DistributedNMPC` (it reads the policy's ``path``,
``geometry``, ``config`` and ``dt``, and its terminal controller for the fallback).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.nmpc.model import THETA_E, X_E, Y_E, S
from controllers.nmpc.problem import Solution
from formation_env.core.faults import REST_ACTION
from formation_env.core.kinematics import twist_between

if TYPE_CHECKING:  # the policy module imports this one
    from controllers.nmpc.policy import RobotState


class PlanActions:
    """Plan -> action: the SE(2) logarithm of the plan's first interval through eq. (6), never non-finite."""

    path: Any
    geometry: Any
    config: Any
    dt: float

    def _action(self, r: RobotState, plan: Solution) -> np.ndarray:
        """Constant wheel speeds that carry the robot from node 0 to node 1 of the plan.

        The env holds wheel speeds over the period, i.e. a constant body twist, which moves the
        robot along a circular arc: inverting that arc (the SE(2) logarithm, the exact inverse
        of :func:`formation_env.core.kinematics.advance_pose`) lands the robot on the plan.
        """
        # scalar Python arithmetic: on these few numbers it is 5x faster than numpy's array calls
        z0, z1 = plan.z[:, 0].tolist(), plan.z[:, 1].tolist()
        (x_0, y_0, th_0, _), (x_1, y_1, th_1, _) = self.path.evaluate(plan.z[S, :2]).tolist()
        u, v, omega = twist_between(*self._pose(z0, x_0, y_0, th_0, r.q), *self._pose(z1, x_1, y_1, th_1, r.q), self.dt)
        wheels = [m0 * u + m1 * v + m2 * omega for m0, m1, m2 in self.geometry.matrix.tolist()]  # eq. (6)
        if not all(math.isfinite(w) for w in wheels):
            raise FloatingPointError("non-finite wheel speeds")
        limit = self.config.wheel_speed_limit
        if max(abs(w) for w in wheels) > limit:
            r.saturations += 1
            wheels = self.geometry.saturate(np.array(wheels)).tolist()
        s_dot = (z1[S] - z0[S]) / self.dt
        a = [*(w / limit for w in wheels), 2.0 * s_dot / self.config.virtual_speed_limit - 1.0]
        return np.array([min(1.0, max(-1.0, x)) for x in a], dtype=np.float32)

    @staticmethod
    def _pose(z: list[float], x_p: float, y_p: float, th_p: float, q: float) -> tuple[float, float, float]:
        """World pose of a robot in error state ``z`` whose virtual vehicle is at ``(x_p, y_p, th_p)``
        on the known path (its own localisation)."""
        c, s = math.cos(th_p), math.sin(th_p)
        x_r, y_r = x_p - q * s, y_p + q * c  # eq. (1)
        return x_r + c * z[X_E] - s * z[Y_E], y_r + s * z[X_E] + c * z[Y_E], th_p + z[THETA_E]

    def _safe_action(self, r: RobotState, plan: Solution, z0: np.ndarray) -> np.ndarray:
        """:meth:`_action`, or if that is not finite the terminal controller's, or rest (counted)."""
        try:
            a = self._action(r, plan)
            if np.isfinite(a).all():
                return a
        except Exception:
            pass
        r.nonfinite_actions += 1
        try:
            z, u = self._terminal_rollout(z0, r.q, steps=1)
            a = self._action(r, Solution(z, u, False, 0, 0.0, "terminal"))
            if np.isfinite(a).all():
                return a
        except Exception:
            pass
        return REST_ACTION.astype(np.float32)
