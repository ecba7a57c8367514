"""From a robot's plan to the env's action: the wheel speeds that carry it along its first interval.

A mixin of :class:`controllers.nmpc.policy.DistributedNMPC` (it reads the policy's ``path``,
``geometry``, ``config`` and ``dt``, and its terminal controller for the fallback).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.nmpc.model import THETA_E, X_E, Y_E, S
from controllers.nmpc.problem import Solution
from formation_env.core.faults import REST_ACTION
from formation_env.core.kinematics import offset_point, twist_between

if TYPE_CHECKING:  # the policy module imports this one
    from controllers.nmpc.policy import RobotState


class PlanActions:
    """Plan -> action: the SE(2) logarithm of the plan's first interval through eq. (6), never non-finite."""

    path: Any
    geometry: Any
    config: Any
    dt: float

    def _pose(self, z: np.ndarray, q: float) -> np.ndarray:
        """World pose of a robot in error state ``z`` (its own localisation on the known path)."""
        x_p, y_p, th_p, _ = self.path.evaluate(z[S])
        x_r, y_r = offset_point(x_p, y_p, th_p, q)  # eq. (1)
        c, s = np.cos(th_p), np.sin(th_p)
        return np.array([x_r + c * z[X_E] - s * z[Y_E], y_r + s * z[X_E] + c * z[Y_E], th_p + z[THETA_E]])

    def _action(self, r: RobotState, plan: Solution) -> np.ndarray:
        """Constant wheel speeds that carry the robot from node 0 to node 1 of the plan.

        The env holds wheel speeds over the period, i.e. a constant body twist, which moves the
        robot along a circular arc: inverting that arc (the SE(2) logarithm, the exact inverse
        of :func:`formation_env.core.kinematics.advance_pose`) lands the robot on the plan.
        """
        p0, p1 = self._pose(plan.z[:, 0], r.q), self._pose(plan.z[:, 1], r.q)
        twist = np.array(twist_between(*p0, *p1, self.dt))
        wheels = self.geometry.wheels_from_twist(twist)
        if not np.all(np.isfinite(wheels)):
            raise FloatingPointError("non-finite wheel speeds")
        if np.max(np.abs(wheels)) > self.config.wheel_speed_limit:
            r.saturations += 1
            wheels = self.geometry.saturate(wheels)
        s_dot = (plan.z[S, 1] - plan.z[S, 0]) / self.dt
        a_s = 2.0 * s_dot / self.config.virtual_speed_limit - 1.0
        return np.clip(np.concatenate([wheels / self.config.wheel_speed_limit, [a_s]]), -1.0, 1.0).astype(np.float32)

    def _safe_action(self, r: RobotState, plan: Solution, z0: np.ndarray) -> np.ndarray:
        """:meth:`_action`, or if that is not finite the terminal controller's, or rest (counted)."""
        try:
            a = self._action(r, plan)
            if np.all(np.isfinite(a)):
                return a
        except Exception:
            pass
        r.nonfinite_actions += 1
        try:
            z, u = self._terminal_rollout(z0, r.q, steps=1)
            a = self._action(r, Solution(z, u, False, 0, 0.0, "terminal"))
            if np.all(np.isfinite(a)):
                return a
        except Exception:
            pass
        return REST_ACTION.astype(np.float32)
