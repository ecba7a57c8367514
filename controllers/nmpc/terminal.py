"""The terminal ingredient of problem (11): the terminal controller, the terminal penalty, and their design.

The paper's ingredient (``"paper"``, kept for comparison): ``V = x_e' P x_e / 2`` (12), ``u^L = -K
(x_e, phi_e, theta_e, eta)`` and the region (15), imposed softly. It cannot give (13) along the
closed loop: ``y_e`` has no feedback, the virtual vehicles keep the formation error as it is (so
the tail interval's coupling cost ``dt W sum_j e_ij^2`` is never paid for), and (15), which should
absorb both, does not contain the equilibrium (its left-hand side is 0 there, not negative).

``"lqr"`` (the default) is the quasi-infinite-horizon construction for the prediction model
itself (:class:`~controllers.nmpc.model.Discretisation`), linearised at the formation on a straight
path, where it splits into three parts:

- the virtual vehicles reach consensus: ``s_dot_i = u_o - g sum_j e_ij``, which ``u_1`` realises
  (``g dt lambda_max = 1/2``, ``lambda`` the graph Laplacian's eigenvalues: every mode of the
  formation error contracts, none overshoots);
- each robot tracks its virtual vehicle along the path: ``u_4 = -K_x (x_e, eta)``, the LQR gain of
  ``(x_e, eta)`` for the stage cost of (10) (the consensus moves ``x_e``: a disturbance here);
- and across it: ``(u_2, u_3) = -K_y (y_e, phi_e, theta_e)``, the LQR gain of that part.

``V = x_e' P x_e / 2 + c/2 sum_j e_ij^2``. ``P`` holds the two parts' Riccati solutions for twice
the stage cost (the margin that absorbs the coupling between the parts), each scaled so that
``x_e`` and ``y_e`` weigh the same (a curved path rotates one into the other; with equal diagonal
weights the rotation leaves ``V``'s diagonal part unchanged, only the cross terms ``x_e eta`` and
``y_e phi_e`` see it). ``c`` is twice the smallest weight for which ``V(next) - V + dt L <= 0`` holds for
the whole linearised team on its graph (:func:`team_decrease`, checked by eigenvalues). Each robot
evaluates its ``V_i`` and its controller from its own state and its neighbours' assumed ``s_hat_j``
at node H, the data Algorithm 1 exchanges.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.linalg import solve_discrete_are

from controllers.nmpc.model import ETA, NU, PHI_E, THETA_E, X_E, Y_E, Discretisation, S, curvature

PAPER_STATES = (X_E, PHI_E, THETA_E, ETA)  # the states the paper's u^L = -K x acts on, one gain each
ALONG, ACROSS = (X_E, ETA), (Y_E, PHI_E, THETA_E)  # the two parts of the error state (their rows in P)


@dataclass(frozen=True)
class TerminalIngredient:
    """``u^L = -gains @ x_e`` (``u_1`` replaced by the consensus where ``consensus``), ``V`` of (12) with ``P``
    (5 x 5) plus ``formation_weight / 2 sum_j e_ij^2``."""

    gains: np.ndarray  # (NU, 5) on x_e = (x_e, y_e, phi_e, theta_e, eta)
    P: np.ndarray  # (5, 5)
    formation_gain: float  # g [1/s]
    formation_weight: float  # c
    consensus: bool  # u_1 sets s_dot = u_o - g sum_j e_ij ("lqr"; else u_1 = -gains[0] @ x_e, "paper")

    def control(self, z, e_sum, kappa_lin, q, u_o, dt: float, cos=np.cos):
        """``u^L`` at node state ``z`` with ``e_sum = sum_j e_ij``, on numpy arrays or CasADi symbols.

        Returns the four inputs as a list (``vertcat`` them for CasADi)."""
        xe = [z[i] for i in range(5)]
        u = [-sum(self.gains[r, i] * xe[i] for i in range(5) if self.gains[r, i] != 0.0) for r in range(NU)]
        if self.consensus:  # u_1 = u_f cos(phi_e) - l_dot for s_dot = u_o - g e_sum, at the interval's middle
            scale = 1.0 - q * curvature(z[S], kappa_lin)
            u_f = z[ETA] + 0.5 * dt * u[3] + u_o * scale
            u[0] = u_f * cos(z[PHI_E] + 0.5 * dt * u[1]) - scale * (u_o - self.formation_gain * e_sum)
        return u

    def penalty(self, xe, e) -> float:
        """``V`` (numpy): ``xe`` the error state (5,), ``e`` the spacing errors to the neighbours."""
        xe, e = np.asarray(xe, dtype=np.float64), np.asarray(e, dtype=np.float64)
        return 0.5 * float(xe @ self.P @ xe) + 0.5 * self.formation_weight * float(e @ e)


def paper(weights) -> TerminalIngredient:
    """The paper's ingredient: ``u^L = -K (x_e, phi_e, theta_e, eta)``, ``P`` diagonal, no formation part."""
    gains = np.zeros((NU, 5))
    for r, i in enumerate(PAPER_STATES):
        gains[r, i] = weights.K[r]
    return TerminalIngredient(gains, np.diag(np.asarray(weights.P, dtype=np.float64)), 0.0, 0.0, False)


def linearised(dt: float, u_o: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of the prediction model over one period at the formation on a straight path."""
    F = Discretisation(dt).function()
    z, u = ca.SX.sym("z", 6), ca.SX.sym("u", NU)
    zn = F(z, u, ca.DM([0.0, 0.0, 0.0]), 0.0, u_o)
    jac = ca.Function("linearised", [z, u], [ca.jacobian(zn, z), ca.jacobian(zn, u)])
    A, B = (np.asarray(m) for m in jac(np.zeros(6), np.zeros(NU)))
    return A, B


def _lqr(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, C: np.ndarray | None = None, D: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Gain and Riccati matrix for ``sum (x_{k+1}' Q x_{k+1} + u_k' R u_k + |C x_k + D u_k|^2)``: the stage
    cost charges the state at the interval's end, as (11) does, and ``C x_k + D u_k`` is an input that the
    part's state and input make (``u_1`` along the path); the cross terms go to the Riccati equation's ``s``."""
    C = np.zeros((0, A.shape[0])) if C is None else C
    D = np.zeros((0, B.shape[1])) if D is None else D
    Qx, Ru, S = A.T @ Q @ A + C.T @ C, R + B.T @ Q @ B + D.T @ D, A.T @ Q @ B + C.T @ D
    P = solve_discrete_are(A, B, Qx, Ru, s=S)
    G = np.linalg.solve(Ru + B.T @ P @ B, B.T @ P @ A + S.T)
    return G, P


def design(weights, graph, dt: float, u_o: float) -> TerminalIngredient:
    """The ``"lqr"`` ingredient for ``weights`` (resolved: ``Q``, ``R``, ``W`` set) on ``graph``."""
    A, B = linearised(dt, u_o)
    Q, R = np.asarray(weights.Q, dtype=np.float64), np.asarray(weights.R, dtype=np.float64)
    gains, P = np.zeros((NU, 5)), np.zeros((5, 5))
    # along the path: (x_e, eta) with u_4, where u_1 = eta + dt u_4 / 2 holds the virtual vehicle at u_o
    # (linearised; the consensus adds g sum_j e_ij, a disturbance to x_e, in team_decrease)
    a, b, u1 = np.ix_(ALONG, ALONG), np.ix_(ALONG, (3,)), B[np.ix_(ALONG, (0,))]
    A_along = A[a] + u1 @ np.array([[0.0, 1.0]])
    B_along = B[b] + 0.5 * dt * u1
    root = np.sqrt(2 * dt * R[0])  # u_1's cost, R_1 (eta + dt u_4 / 2)^2
    G, Pa = _lqr(
        A_along,
        B_along,
        2 * dt * np.diag(Q[list(ALONG)]),
        2 * dt * np.diag(R[[3]]),
        C=root * np.array([[0.0, 1.0]]),
        D=root * np.array([[0.5 * dt]]),
    )
    gains[np.ix_((3,), ALONG)] = G  # V = zeta' P zeta / 2 is (a multiple of) the Riccati cost zeta' Pa zeta
    # across it: (y_e, phi_e, theta_e) with (u_2, u_3)
    c_, d_ = np.ix_(ACROSS, ACROSS), np.ix_(ACROSS, (1, 2))
    G, Pc = _lqr(A[c_], B[d_], 2 * dt * np.diag(Q[list(ACROSS)]), 2 * dt * np.diag(R[[1, 2]]))
    # on a curved path x_e and y_e rotate into each other at k_p s_dot (eq. (9)): the same weight on both
    # leaves V's diagonal part blind to that rotation (each part's V scaled up stays a Lyapunov function
    # of its part)
    big = max(Pa[0, 0], Pc[0, 0])
    P[a], P[c_] = 2 * Pa * big / Pa[0, 0], 2 * Pc * big / Pc[0, 0]
    gains[np.ix_((1, 2), ACROSS)] = G
    if not graph.edges or weights.W == 0.0:  # the virtual vehicle at u_o: nothing to pay for the formation
        if team_decrease(A, B, gains, P, weights, graph, dt, 0.0, 0.0) > _tolerance(P):
            raise ValueError("terminal: the terminal controller does not decrease V (check Q, R)")
        return TerminalIngredient(gains, P, 0.0, 0.0, True)
    lam = np.linalg.eigvalsh(graph.laplacian())
    g = 0.5 / (dt * lam[-1])
    c = 2.0 * _formation_weight(A, B, gains, P, weights, graph, dt, g)
    return TerminalIngredient(gains, P, float(g), float(c), True)


def _tolerance(P: np.ndarray) -> float:
    """The rounding allowed to :func:`team_decrease` at the equilibrium's null directions."""
    return 1e-12 * max(1.0, float(np.abs(P).max()))


def team_decrease(A, B, gains, P, weights, graph, dt: float, g: float, c: float) -> float:
    """Largest eigenvalue of ``V(next) - V + dt L`` for the linearised team along the path (the
    ``(x_e, eta, s)`` parts of every robot, one shift of all ``s`` together removed): ``<= 0`` where
    (13) holds with the coupling term."""
    return float(np.linalg.eigvalsh(team_matrix(A, B, gains, P, weights, graph, dt, g, c)).max())


def team_matrix(A, B, gains, P, weights, graph, dt: float, g: float, c: float) -> np.ndarray:
    """The quadratic form of :func:`team_decrease` on the team state ``(x_e, eta, s)`` of robot 0, 1, ...
    (symmetric, the common shift of every ``s`` projected out)."""
    n, Q, R, W = graph.n, weights.Q, weights.R, weights.W
    lap = graph.laplacian()
    rows, inputs = (X_E, ETA, S), (0, 3)  # per robot: its (x_e, eta, s) and (u_1, u_4)
    a, b = A[np.ix_(rows, rows)], B[np.ix_(rows, inputs)]
    m = 3 * n
    # per robot: u_4 = -K (x_e, eta); u_1 = eta + dt u_4 / 2 + g sum_j (s_i - s_j) (the consensus, linearised)
    K = np.zeros((2, 3))
    K[1, :2] = -gains[3, X_E], -gains[3, ETA]
    K[0] = np.array([0.0, 1.0, 0.0]) + 0.5 * dt * K[1]
    T, U = np.zeros((m, m)), np.zeros((2 * n, m))  # next state and inputs, of the team state
    for i in range(n):
        own = slice(3 * i, 3 * i + 3)
        U[2 * i : 2 * i + 2, own] = K
        U[2 * i, 2::3] += g * lap[i]
    for i in range(n):
        own = slice(3 * i, 3 * i + 3)
        T[own, own] = a
        T[own] += b @ U[2 * i : 2 * i + 2]
    Vm, Sm = np.zeros((m, m)), np.zeros((m, m))  # V and the stage cost at the next node
    for i in range(n):
        idx = [3 * i, 3 * i + 1]
        Vm[np.ix_(idx, idx)] += 0.5 * P[np.ix_(ALONG, ALONG)]
        Sm[np.ix_(idx, idx)] += dt * np.diag([Q[X_E], Q[ETA]])
    # formation: sum_i sum_j e_ij^2 = 2 s' lap s, and V's part c/2 of it per robot
    D = np.arange(n) * 3 + 2
    Vm[np.ix_(D, D)] += c * lap
    Sm[np.ix_(D, D)] += 2 * dt * W * lap
    Ru = dt * np.diag(np.tile([R[0], R[3]], n))
    M = T.T @ Vm @ T - Vm + T.T @ Sm @ T + U.T @ Ru @ U
    shift = np.zeros(m)  # the common shift of every s changes no e_ij
    shift[D] = 1.0 / np.sqrt(n)
    proj = np.eye(m) - np.outer(shift, shift)
    M = proj @ M @ proj
    return 0.5 * (M + M.T)


def _formation_weight(A, B, gains, P, weights, graph, dt: float, g: float) -> float:
    """The smallest ``c`` (bisection, relative 1e-3) with :func:`team_decrease` ``<= 0``."""
    tol = _tolerance(P)
    lo, hi = 0.0, max(weights.W, 1e-6)
    while team_decrease(A, B, gains, P, weights, graph, dt, g, hi) > tol:
        lo, hi = hi, 2.0 * hi
        if hi > 1e9:
            raise ValueError("terminal: no formation weight makes the terminal controller decrease V (check Q, R, W)")
    while hi - lo > 1e-3 * hi:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if team_decrease(A, B, gains, P, weights, graph, dt, g, mid) <= tol else (mid, hi)
    return hi


def terminal_ingredient(weights, graph, dt: float, u_o: float) -> TerminalIngredient:
    """The ingredient ``weights.terminal`` names, for resolved ``weights`` on ``graph``."""
    return paper(weights) if weights.terminal == "paper" else design(weights, graph, dt, u_o)
