"""The robot model inside the NMPC: eq. (9) extended with ``s``, from the env's own kinematics.

The dynamics are :func:`formation_env.core.model.kinematics.error_dynamics` called on CasADi symbols,
so the controller and the environment share one model. Along the short horizon the path
curvature is linearised about the guessed arc length of each shooting node,
``k_p(s) ~ k_bar + dk (s - s_bar)``, which keeps the NLP a pure SX expression graph (the table
look-up of the path itself is not differentiable in SX) and is exact to second order.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

from formation_env.core.model.kinematics import error_dynamics

NX = 6  # x_e, y_e, phi_e, theta_e, eta, s
X_E, Y_E, PHI_E, THETA_E, ETA, S = range(NX)  # the layout of the NMPC's state z
ERROR_STATE = slice(X_E, ETA + 1)  # (x_e, y_e, phi_e, theta_e, eta) of eq. (9)
NU = 4  # u_1..u_4 of eq. (8)


def curvature(s: ca.SX, kappa_lin: ca.SX) -> ca.SX:
    """Linearised path curvature; ``kappa_lin = (k_bar, dk, s_bar)``."""
    return kappa_lin[0] + kappa_lin[1] * (s - kappa_lin[2])


def rates(z: ca.SX, u: ca.SX, kappa_lin: ca.SX, q: ca.SX, u_o: ca.SX) -> ca.SX:
    """``dz/dt`` for ``z = (x_e, y_e, phi_e, theta_e, eta, s)`` under inputs ``u`` (eq. (9))."""
    xe_dot, s_dot = error_dynamics(
        [z[i] for i in range(X_E, ETA + 1)],
        [u[i] for i in range(NU)],
        curvature(z[S], kappa_lin),
        q,
        u_o,
        ca.sin,
        ca.cos,
    )
    return ca.vertcat(*xe_dot, s_dot)


def body_motion(z: ca.SX, u: ca.SX, kappa_lin: ca.SX, q: ca.SX, u_o: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
    """Body twist ``(u, v, omega)`` of the robot in state ``z`` under inputs ``u`` (inverse of eq. (8)).

    Forward speed ``u_f = eta + u_r`` in the body direction ``phi_e - theta_e``, and
    ``omega = u_3 + omega_r`` with ``omega_r = k(l) l_dot``, the turn rate of the reference frame.
    """
    kappa = curvature(z[S], kappa_lin)
    scale = 1.0 - q * kappa
    u_f = z[ETA] + u_o * scale
    l_dot = u_f * ca.cos(z[PHI_E]) - u[0]
    beta = z[PHI_E] - z[THETA_E]
    return u_f * ca.cos(beta), u_f * ca.sin(beta), u[2] + kappa / scale * l_dot


@dataclass(frozen=True)
class Discretisation:
    """RK4 over one control period ``dt`` with ``steps`` sub-steps (multiple shooting)."""

    dt: float
    steps: int = 1

    def function(self) -> ca.Function:
        """``F(z, u, kappa_lin, q, u_o) -> z_next``, built once."""
        z, u = ca.SX.sym("z", NX), ca.SX.sym("u", NU)
        kl, q, u_o = ca.SX.sym("kappa_lin", 3), ca.SX.sym("q"), ca.SX.sym("u_o")
        h = self.dt / self.steps
        x = z
        for _ in range(self.steps):
            k1 = rates(x, u, kl, q, u_o)
            k2 = rates(x + h / 2 * k1, u, kl, q, u_o)
            k3 = rates(x + h / 2 * k2, u, kl, q, u_o)
            k4 = rates(x + h * k3, u, kl, q, u_o)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function("F", [z, u, kl, q, u_o], [x], ["z", "u", "kappa_lin", "q", "u_o"], ["z_next"])
