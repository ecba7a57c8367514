"""Omnidirectional robot kinematics (paper eq. (5)-(9)): the one source of truth for the model.

Robot and wheel kinematics act on numpy arrays with a leading batch axis. The error-state model
:func:`error_dynamics` is written with plain arithmetic and injected ``sin``/``cos`` so that the
very same function runs on numpy arrays (the env, the tests) and on CasADi symbols (the NMPC).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from formation_env.core.model.arith import modulo
from formation_env.core.runtime.jit import helper, jit, kernel

FloatArray = NDArray[np.float64]

__all__ = [
    "WheelGeometry",
    "advance_pose",
    "twist_between",
    "integrate_pose",
    "offset_point",
    "reference_pose",
    "wrap_angle",
    "wrap_angle1",
    "error_dynamics",
]

TWO_PI = 2.0 * np.pi


@jit
def wrap_angle(a: Any) -> Any:
    """Wrap angles into ``[-pi, pi)`` (a float, or an array of any shape)."""
    return (a + np.pi) % TWO_PI - np.pi


@helper
def wrap_angle1(a: float) -> float:
    """:func:`wrap_angle` of one float, bit for bit, for compiled kernels.

    The modulo is :func:`formation_env.core.model.arith.modulo`, which skips the float modulo's ``fmod``
    call for angles within a turn of the range (every angle a step wraps).
    """
    return modulo(a + np.pi, TWO_PI) - np.pi


@jit
def offset_point(x_p: Any, y_p: Any, theta_p: Any, q: Any) -> tuple[Any, Any]:
    """Eq. (1): the point at lateral offset ``q`` (left positive) from the path point ``(x_p, y_p)``."""
    return x_p - q * np.sin(theta_p), y_p + q * np.cos(theta_p)


def reference_pose(path_row: FloatArray, q: Any) -> FloatArray:
    """Eq. (1): reference pose with offset ``q`` from the path state ``(x_p, y_p, theta_p, ...)``.

    Args:
        path_row: ``(..., >=3)`` rows from :meth:`formation_env.core.model.reference_paths.Path.evaluate`.
        q: offsets broadcastable to ``path_row.shape[:-1]`` [m].

    Returns:
        ``(..., 3)`` poses ``(x_r, y_r, theta_r)``.
    """
    row = np.asarray(path_row, dtype=np.float64)
    q = np.broadcast_to(np.asarray(q, dtype=np.float64), row.shape[:-1])
    th = row[..., 2]
    x, y = offset_point(row[..., 0], row[..., 1], th, q)
    return np.stack([x, y, th], axis=-1)


@dataclass(frozen=True)
class WheelGeometry:
    """Three-wheeled omni base of eq. (6).

    The paper does not give alpha and L_w; these defaults are those of a typical three-wheeled
    RoboCup-style omni robot (wheels at 60 degree spacing from the lateral axis).
    """

    alpha: float = np.pi / 6  # [rad] wheel orientation in the body frame
    wheel_base: float = 0.2  # [m] L_w, distance from a wheel to the robot's centre
    wheel_speed_limit: float = 1.9  # [m/s] |nu_k| <= this (nu_min = -nu_max)

    @property
    def matrix(self) -> FloatArray:
        """The 3x3 matrix of eq. (6) mapping body twist (u, v, omega) to wheel speeds nu."""
        ca, sa, lw = np.cos(self.alpha), np.sin(self.alpha), self.wheel_base
        return np.array([[ca, sa, lw], [-ca, sa, lw], [0.0, -1.0, lw]])

    @property
    def inverse(self) -> FloatArray:
        """Wheel speeds to body twist (the inverse of eq. (6))."""
        return np.linalg.inv(self.matrix)

    def wheels_from_twist(self, twist: FloatArray) -> FloatArray:
        """Eq. (6): ``(..., 3)`` body twist (u, v, omega) [m/s, m/s, rad/s] to wheel speeds [m/s]."""
        return np.asarray(twist) @ self.matrix.T

    def twist_from_wheels(self, wheels: FloatArray) -> FloatArray:
        """Inverse of eq. (6): ``(..., 3)`` wheel speeds [m/s] to body twist (u, v, omega)."""
        return np.asarray(wheels) @ self.inverse.T

    def saturate(self, wheels: FloatArray) -> FloatArray:
        """Scale each robot's wheel speeds down uniformly (keeping the motion's direction)."""
        wheels = np.asarray(wheels, dtype=np.float64)
        peak = np.max(np.abs(wheels), axis=-1, keepdims=True)
        return wheels * np.minimum(1.0, self.wheel_speed_limit / np.maximum(peak, 1e-12))


@jit
def advance_pose(x: float, y: float, theta: float, u: float, v: float, omega: float, dt: float):
    """Exact integration of eq. (5) for a body twist held constant over ``dt``.

    A constant body twist moves the robot along a circular arc: the displacement is the body
    velocity, rotated by the mid-step heading and shortened by ``sin(h) / h`` with ``h`` half the
    turn. Exact (no discretisation error) and finite as omega -> 0.

    Returns:
        ``(x, y, theta)`` after ``dt`` (theta not wrapped).
    """
    half = 0.5 * omega * dt
    shrink = np.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0
    mid = theta + half
    c = np.cos(mid) * shrink * dt
    s = np.sin(mid) * shrink * dt
    return x + c * u - s * v, y + s * u + c * v, theta + 2.0 * half


@jit
def twist_between(x0: float, y0: float, theta0: float, x1: float, y1: float, theta1: float, dt: float):
    """The body twist held over ``dt`` that carries pose 0 to pose 1: the inverse of :func:`advance_pose`.

    This is the SE(2) logarithm: the turn ``h`` is the heading change (wrapped), and the body
    velocity is the displacement rotated back by the mid-step heading and lengthened by
    ``h / sin(h)``.

    Returns:
        ``(u, v, omega)`` [m/s, m/s, rad/s].
    """
    dth = wrap_angle(theta1 - theta0)
    half = 0.5 * dth
    shrink = np.sin(half) / half if abs(half) > 1e-9 else 1.0 - half * half / 6.0
    mid = theta0 + half
    c, s = np.cos(mid), np.sin(mid)
    dx, dy = (x1 - x0) / (shrink * dt), (y1 - y0) / (shrink * dt)
    return c * dx + s * dy, -s * dx + c * dy, dth / dt


@kernel
def _advance_many(pose, twist, dt, out):
    for k in range(pose.shape[0]):
        x, y, th = advance_pose(pose[k, 0], pose[k, 1], pose[k, 2], twist[k, 0], twist[k, 1], twist[k, 2], dt)
        out[k, 0] = x
        out[k, 1] = y
        out[k, 2] = th


def integrate_pose(pose: FloatArray, twist: FloatArray, dt: float) -> FloatArray:
    """Vectorised :func:`advance_pose`: ``(..., 3)`` poses and body twists to poses after ``dt``."""
    pose, twist = np.broadcast_arrays(np.asarray(pose, dtype=np.float64), np.asarray(twist, dtype=np.float64))
    flat = np.empty((pose.size // 3, 3))
    _advance_many(np.ascontiguousarray(pose.reshape(-1, 3)), np.ascontiguousarray(twist.reshape(-1, 3)), dt, flat)
    return flat.reshape(pose.shape)


def error_dynamics(
    xe: Sequence[Any],
    ue: Sequence[Any],
    kappa_p: Any,
    q: Any,
    u_o: Any,
    sin: Callable[[Any], Any] = np.sin,
    cos: Callable[[Any], Any] = np.cos,
) -> tuple[tuple[Any, Any, Any, Any, Any], Any]:
    """Error-state model of eq. (9), extended with the virtual vehicle's arc length ``s``.

    Works on numpy arrays (any shape, broadcasting) and on CasADi ``SX``/``MX`` scalars: pass
    ``sin=casadi.sin, cos=casadi.cos``.

    Args:
        xe: ``(x_e, y_e, phi_e, theta_e, eta)``: position error in the Serret-Frenet frame of the
            offset path [m], motion-direction and heading errors [rad], speed error
            ``eta = u_f - u_r`` [m/s].
        ue: ``(u_1, u_2, u_3, u_4)`` of eq. (8).
        kappa_p: reference-path curvature ``k_p(s)`` at the virtual vehicle [1/m].
        q: lateral offset of this robot [m].
        u_o: desired forward speed along the reference path [m/s].

    Returns:
        ``(d/dt xe, d/dt s)``: the five rates of eq. (9) and the virtual vehicle speed.
    """
    x_e, y_e, phi_e, _theta_e, eta = xe
    u1, u2, u3, u4 = ue
    scale = 1.0 - q * kappa_p  # eq. (4): dl/ds
    u_r = u_o * scale  # eq. (2)
    kappa_l = kappa_p / scale  # eq. (3)
    u_f = eta + u_r
    l_dot = u_f * cos(phi_e) - u1  # eq. (8), first row
    rates = (
        y_e * kappa_l * l_dot + u1,
        -x_e * kappa_l * l_dot + u_f * sin(phi_e),
        u2,
        u3,
        u4,
    )
    return rates, l_dot / scale
