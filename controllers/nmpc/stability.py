"""The paper's sufficient stability conditions (Sec. III-A and III-B), evaluated for given data.

- (14): each terminal-controller gain and the weights must make ``V_dot + L <= 0`` per component;
- Assumption 4: ``lambda_min(Q_S) <= lambda_2(W_S)`` and ``lambda_max(Q_S) <= lambda_max(W_S)``,
  with ``Q_S = diag(Q_1..Q_N)`` and ``W_S = W C C^T`` the weighted Laplacian;
- ``w_T = lambda_max(W_S)``, the weight of the terminal region (15);
- eq. (20): the largest update period ``delta_max`` for which Theorem 1 guarantees convergence,
  with ``xi`` of eq. (17), for a given level-set radius ``r``, bound ``rho_max`` (Assumption 2),
  Lipschitz constant ``K`` (Assumption 3b) and input bound ``u_max``.

The paper gives no values for ``r``, ``rho_max``, ``K`` and ``u_max``; the defaults below are
illustrative and say so in the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.nmpc.options import Weights
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.formation import FormationGraph

PAPER_GRAPH = FormationGraph(3, ((0, 1, -0.4), (1, 2, -0.4)))


@dataclass
class StabilityReport:
    """Which of the paper's conditions hold, with the numbers behind them."""

    inequalities_14: dict[str, float]  # left-hand sides, must be <= 0
    lambda_min_Q: float
    lambda_max_Q: float
    lambda_2_W: float
    lambda_max_W: float
    w_T: float
    xi: float
    delta_max: float
    delta: float
    inputs: dict[str, float] = field(default_factory=dict)

    @property
    def holds(self) -> dict[str, bool]:
        out = {f"(14) {k}": v <= 0.0 for k, v in self.inequalities_14.items()}
        out["Assumption 4: lambda_min(Q_S) <= lambda_2(W_S)"] = self.lambda_min_Q <= self.lambda_2_W
        out["Assumption 4: lambda_max(Q_S) <= lambda_max(W_S)"] = self.lambda_max_Q <= self.lambda_max_W
        out["graph connected: lambda_2(W_S) > 0"] = self.lambda_2_W > 0.0
        out["update period: delta <= delta_max (eq. (20))"] = self.delta <= self.delta_max
        return out

    def __str__(self) -> str:
        lines = ["condition                                              value         holds"]
        values = [
            *self.inequalities_14.values(),
            self.lambda_min_Q - self.lambda_2_W,
            self.lambda_max_Q - self.lambda_max_W,
            self.lambda_2_W,
            self.delta - self.delta_max,
        ]
        for (name, ok), v in zip(self.holds.items(), values):
            lines.append(f"{name:54s} {v:+.4e}   {'yes' if ok else 'NO'}")
        lines.append(
            f"lambda_min(Q_S)={self.lambda_min_Q:.4g}  lambda_max(Q_S)={self.lambda_max_Q:.4g}  "
            f"lambda_2(W_S)={self.lambda_2_W:.4g}  lambda_max(W_S)=w_T={self.lambda_max_W:.4g}"
        )
        lines.append(f"xi={self.xi:.4g}  delta_max={self.delta_max:.4g} s  delta={self.delta:.4g} s  for {self.inputs}")
        return "\n".join(lines)


def check_stability_conditions(
    weights: Weights | None = None,
    graph: FormationGraph | None = None,
    dt: float = 0.12,
    horizon: int = 3,
    r: float = 0.5,
    rho_max: float = 1.0,
    lipschitz: float = 1.0,
    u_max: float = 3.8,
) -> StabilityReport:
    """Evaluate the paper's conditions; with no arguments, for the paper's weights and graph.

    Args:
        weights: Q, R, P, K, W, kappa (default: the paper's Sec. IV values).
        graph: the formation graph (default: the paper's chain R1 - R2 - R3).
        dt: update period delta [s]; ``horizon`` intervals make Tp.
        r: radius of the ball of Theorem 1, ``0 < r < rho_max``.
        rho_max: bound of Assumption 2.
        lipschitz: Lipschitz constant K >= 1 of Assumption 3(b).
        u_max: bound on the stacked input norm.
    """
    w = (weights or Weights()).resolve(FormationConfig())  # Q, R, W left open: the paper's, the env's defaults
    graph = graph or PAPER_GRAPH
    if not 0.0 < r < rho_max:
        raise ValueError(f"r: expected 0 < r < rho_max = {rho_max}, got {r}")
    if lipschitz < 1.0:
        raise ValueError(f"lipschitz: expected K >= 1 (Assumption 3b), got {lipschitz}")
    P, Q, R, K = (np.asarray(v, dtype=float) for v in (w.P, w.Q, w.R, w.K))
    # (14): for x_e, phi_e, theta_e, eta with gains k_1..k_4 and P/Q entries 1, 3, 4, 5
    rows = {"x_e": (0, 0), "phi_e": (2, 1), "theta_e": (3, 2), "eta": (4, 3)}
    ineq = {name: float(-P[i] * K[j] + Q[i] + K[j] ** 2 * R[j]) for name, (i, j) in rows.items()}
    q_sigma = np.tile(Q, graph.n)
    lam_w = np.linalg.eigvalsh(graph.laplacian(w.W))
    lam_2 = float(lam_w[1]) if graph.n > 1 else 0.0
    lam_max = float(lam_w[-1])
    tp = horizon * dt
    xi = w.W * w.kappa * 4.0 * rho_max * 2.0 * len(graph.edges) * tp  # eq. (17)
    delta_max = (r / 2.0) ** 2 * q_sigma.min() / (xi + lipschitz * rho_max * (rho_max + u_max) * lam_max)  # eq. (20)
    return StabilityReport(
        ineq,
        float(q_sigma.min()),
        float(q_sigma.max()),
        lam_2,
        lam_max,
        lam_max,
        float(xi),
        float(delta_max),
        dt,
        {"r": r, "rho_max": rho_max, "K": lipschitz, "u_max": u_max, "Tp": tp},
    )
