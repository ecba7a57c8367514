"""The NMPC's options: its weights and constants (:class:`Weights`) and its SQP (:class:`SqpOptions`).

Both are frozen dataclasses checked at construction (:mod:`controllers.nmpc.checks`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from controllers.nmpc.checks import check_sqp_options, check_weights

QP_SOLVERS = ("qrqp", "hpipm", "osqp", "daqp")  # convex QP solvers of CasADi 3.8 that solve this QP


@dataclass(frozen=True)
class Weights:
    """The NMPC's weights of eq. (10) and (12), the gains K of Sec. III-A and its constants.

    ``Q``, ``R`` and ``W`` are the stage cost of eq. (10), which is also the env's reward: left at
    ``None`` they are read from the env's config (``state_weights``, ``input_weights``,
    ``formation_weight``) by :meth:`resolve`, so that the controller minimises the cost the env
    charges; give them to override. ``P``, ``K``, ``kappa`` and the terminal region's weight are
    the NMPC's own (the paper's Sec. IV values).

    Checked at construction (:func:`controllers.nmpc.checks.check_weights`): finite, ``Q``, ``P``,
    ``W``, ``terminal_region_weight`` >= 0, ``R``, ``K``, ``kappa`` > 0, each at most 1e6 (``K``
    1e3); ``terminal`` one of ``"lqr"``, ``"paper"``.
    """

    Q: tuple[float, ...] | None = None  # diag Q of eq. (10); None: the env's state_weights
    R: tuple[float, ...] | None = None  # diag R of eq. (10); None: the env's input_weights
    # the paper's terminal penalty (12), diag P, and controller u^L = -K (x_e, phi_e, theta_e, eta): the
    # ingredient of terminal="paper"; with "lqr" they only feed the paper's conditions (14) and (15)'s report
    P: tuple[float, ...] = (0.12, 0.12, 0.02, 0.02, 0.12)
    K: tuple[float, ...] = (0.5, 0.5, 0.5, 0.5)
    W: float | None = None  # W of eq. (10); None: the env's formation_weight
    kappa: float = 10.0  # compatibility constant: |s - s_hat| <= dt^2 kappa
    # the terminal controller and penalty (controllers/nmpc/terminal.py): "lqr", designed so that (13)
    # holds with the formation's coupling term, or "paper", u^L = -K x_e with the diagonal P above
    terminal: str = "lqr"
    terminal_region_weight: float = 100.0  # rho_T of the soft terminal region (15), with terminal="paper"

    def __post_init__(self) -> None:
        check_weights(self)  # ranges in controllers/nmpc/checks.py; sequences become tuples of floats

    def resolve(self, config: Any) -> Weights:
        """These weights with ``Q``, ``R``, ``W`` left at ``None`` read from the env's ``config``."""
        return replace(
            self,
            Q=config.state_weights if self.Q is None else self.Q,
            R=config.input_weights if self.R is None else self.R,
            W=config.formation_weight if self.W is None else self.W,
        )


QRQP_MAX_HORIZON = 5  # qpsol="auto": CasADi's qrqp up to this horizon, HPIPM beyond (bench_nmpc.py)


@dataclass(frozen=True)
class SqpOptions:
    """The Gauss-Newton SQP (CasADi ``sqpmethod``) and its QP solver."""

    qpsol: str = "auto"  # "qrqp", "hpipm", or "auto": qrqp up to QRQP_MAX_HORIZON intervals, HPIPM beyond
    max_iter: int = 25  # SQP iterations before the update is handed to IPOPT
    tol_pr: float = 1e-5  # primal infeasibility tolerance (constraint units: m, m/s)
    tol_du: float = 1e-3  # dual infeasibility tolerance (of the COST_SCALE-d objective)
    min_step_size: float = 1e-10  # a smaller step ends the SQP (CasADi reports it as not converged)
    hessian_shift: float = 1e-9  # added to the Gauss-Newton Hessian: strictly convex QPs
    qp_max_iter: int = 100  # qrqp active-set iterations per QP
    # HPIPM's preset: "speed" solves this QP to the SQP's tolerances at about half the time of
    # "robust", CasADi's default (bench_nmpc.py at horizon 20)
    hpipm_mode: str = "speed"
    # HPIPM's residual tolerances (stationarity, equality, inequality, complementarity; its presets
    # use 1e-6 to 1e-8): a QP step needs no more accuracy than the SQP's tolerances above (same SQP
    # iterations and errors, one interior-point iteration fewer per QP)
    hpipm_tol: float = 1e-5
    # the qrqp SQP and the post-solve evaluation compiled to C once (controllers/nmpc/codegen.py:
    # needs a C compiler, cached on disk; the same iterates, bit for bit); without a compiler, or
    # False, CasADi evaluates them itself
    codegen: bool = True

    def __post_init__(self) -> None:
        check_sqp_options(self, ("auto", *QP_SOLVERS))  # ranges in controllers/nmpc/checks.py

    def qp_solver(self, horizon: int) -> str:
        """The QP solver for ``horizon`` intervals."""
        if self.qpsol == "auto":
            return "qrqp" if horizon <= QRQP_MAX_HORIZON else "hpipm"
        return self.qpsol

    def qp_options(self, horizon: int) -> dict:
        common = {"error_on_fail": False}
        if self.qp_solver(horizon) == "qrqp":
            return {
                **common,
                "print_iter": False,
                "print_header": False,
                "print_info": False,
                "max_iter": self.qp_max_iter,
            }
        if self.qp_solver(horizon) == "hpipm":
            tol = self.hpipm_tol
            hpipm = {"mode": self.hpipm_mode, "res_g_max": tol, "res_b_max": tol, "res_d_max": tol, "res_m_max": tol}
            return {**common, "hpipm": hpipm}
        return common
