"""From a robot's plan to the env's action: the wheel speeds that carry it along its first interval.

A mixin of :class:`controllers.nmpc.policy.DistributedNMPC` (it reads the policy's ``geometry``,
``config``, ``dt``, path tables and wheel matrix, and its terminal controller for the fallback).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.nmpc.kernels import plan_action
from controllers.nmpc.problem import Solution
from formation_env.core.model.injected_faults import REST_ACTION

if TYPE_CHECKING:  # the policy module imports this one
    from controllers.nmpc.policy import RobotState


class PlanActions:
    """Plan -> action: the SE(2) logarithm of the plan's first interval through eq. (6), never non-finite."""

    geometry: Any
    config: Any
    dt: float
    _tables: tuple  # the path's arc-length tables (formation_env.core.model.reference_paths.Path.tables)
    _wheel_matrix: np.ndarray  # the matrix of eq. (6), geometry.matrix

    def _action(self, r: RobotState, plan: Solution) -> np.ndarray:
        """Constant wheel speeds that carry the robot from node 0 to node 1 of the plan.

        The env holds wheel speeds over the period, i.e. a constant body twist, which moves the
        robot along a circular arc: inverting that arc (the SE(2) logarithm, the exact inverse
        of :func:`formation_env.core.model.kinematics.advance_pose`) lands the robot on the plan.
        """
        out = np.empty(4, dtype=np.float32)
        # one compiled pass: the poses of eq. (1) and (7) at nodes 0 and 1 (the robot's own
        # localisation on the known path), the logarithm, eq. (6), the wheel limit, s_dot
        limits = self.config.wheel_speed_limit, self.config.virtual_speed_limit
        flag = plan_action(plan.z, r.q, self.dt, self._wheel_matrix, *limits, out, *self._tables)
        if flag < 0:
            raise FloatingPointError("non-finite wheel or virtual-vehicle speed")
        r.saturations += flag  # 1: scaled down uniformly, keeping the motion's direction
        return out

    def _safe_action(self, r: RobotState, plan: Solution, z0: np.ndarray) -> np.ndarray:
        """:meth:`_action` (always finite), or if that fails the terminal controller's, or rest (counted)."""
        try:
            return self._action(r, plan)
        except Exception:
            pass
        r.nonfinite_actions += 1
        try:
            z, u = self._terminal_rollout(z0, r.q, steps=1)
            return self._action(r, Solution(z, u, False, 0, 0.0, "terminal"))
        except Exception:
            pass
        return REST_ACTION.astype(np.float32)
