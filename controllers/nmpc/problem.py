"""One robot's optimal control problem (11), built once as a parametric NLP and re-solved.

Decision variables (multiple shooting): states ``Z = (x_e, y_e, phi_e, theta_e, eta, s)`` at the
``H + 1`` nodes and inputs ``U = (u_1..u_4)`` on the ``H`` intervals of length ``dt``. Parameters:
the robot's offset and speed, the linearised curvature at each node, its own assumed trajectory
``s_hat_i`` and, per neighbour slot, a mask, ``p_ij`` and the assumed trajectory ``s_hat_j``.

- cost: eq. (10) integrated by the rectangle rule (inputs on intervals 0..H-1, states and the
  coupling term at nodes 1..H) and the terminal penalty of :mod:`controllers.nmpc.terminal` (with
  the paper's ingredient, ``Weights(terminal="paper")``, (12) and the terminal region (15) as a soft
  constraint ``rho_T max(0, g_15)^2``, as the paper enforces its terminal constraints softly);
- constraints: the RK4 dynamics, wheel limits through eq. (6) at every interval, the virtual
  vehicle's advance per interval within ``[0, s_dot_max dt]``, and the compatibility constraint
  ``|s_k - s_hat_i,k| <= dt^2 kappa`` (its bounds are opened on the first update).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import cached_property

import casadi as ca
import numpy as np

from controllers.nmpc.buffers import Buffered, arrays
from controllers.nmpc.codegen import compile_function
from controllers.nmpc.kernels import EMPTY, read_solution, write_inputs
from controllers.nmpc.model import (
    ERROR_STATE,
    ETA,
    NU,
    NX,
    PHI_E,
    Y_E,
    Discretisation,
    S,
    body_motion,
    curvature,
)
from controllers.nmpc.options import QP_SOLVERS, QRQP_MAX_HORIZON, SqpOptions, Weights
from controllers.nmpc.terminal import TerminalIngredient

SOLVERS = ("ipopt", "gauss-newton")
__all__ = ["LocalProblem", "ParameterLayout", "Solution", "SqpOptions", "Weights", "QP_SOLVERS", "QRQP_MAX_HORIZON"]


@dataclass(frozen=True)
class ParameterLayout:
    """The parameter vector ``p`` of problem (11): field names, shapes and order, defined once.

    Matrices are stored column-major, as ``casadi.vec`` and ``casadi.reshape`` read them.
    """

    horizon: int
    n_slots: int

    @cached_property
    def fields(self) -> tuple[tuple[str, tuple[int, int]], ...]:
        H1, D = self.horizon + 1, self.n_slots
        return (
            ("q", (1, 1)),  # [m] the robot's offset from the path
            ("u_o", (1, 1)),  # [m/s] the desired forward speed
            ("kappa_lin", (3, H1)),  # (k_bar, dk/ds, s_bar) of the linearised curvature per node
            ("s_own", (H1, 1)),  # [m] the robot's own assumed trajectory s_hat_i
            ("mask", (D, 1)),  # 1 where a neighbour slot holds a received trajectory
            ("p_ij", (D, 1)),  # [m] desired spacing s_i - s_j = -p_ij per slot
            ("s_nb", (H1, D)),  # [m] the neighbours' assumed trajectories s_hat_j
        )

    @property
    def size(self) -> int:
        return sum(r * c for _, (r, c) in self.fields)

    def symbols(self) -> tuple[ca.SX, dict[str, ca.SX]]:
        """The symbolic vector ``p`` and a view of each field."""
        p = ca.SX.sym("p", self.size)
        views, start = {}, 0
        for name, (r, c) in self.fields:
            views[name] = ca.reshape(p[start : start + r * c], r, c)
            start += r * c
        return p, views

    def pack(self, **values: np.ndarray | float) -> np.ndarray:
        """Numeric ``p`` from every field (shapes as in :attr:`fields`)."""
        if values.keys() != self._names:
            raise ValueError(f"parameters: expected {[n for n, _ in self.fields]}, got {sorted(values)}")
        parts = []
        for name, (r, c) in self.fields:
            v = np.asarray(values[name], dtype=np.float64)
            if v.size != r * c:
                raise ValueError(f"parameters: {name} needs {r}x{c} values, got shape {v.shape}")
            parts.append(v.ravel(order="F") if v.ndim == 2 and v.shape == (r, c) else v.reshape(r, c).ravel(order="F"))
        return np.concatenate(parts)

    @cached_property
    def _names(self) -> set[str]:
        return {name for name, _ in self.fields}


@dataclass
class Solution:
    """What one solve returns (or the fallback that replaced it)."""

    z: np.ndarray  # (NX, H + 1)
    u: np.ndarray  # (NU, H)
    success: bool
    iterations: int
    seconds: float
    status: str = ""
    lam: tuple = field(default=(), repr=False)  # multipliers for the next warm start
    tail: tuple | None = field(default=None, repr=False)  # terminal-controller step beyond node H
    rescued: bool = False  # the fast solver failed and IPOPT solved instead
    w: np.ndarray | None = field(default=None, repr=False)  # the solver's decision vector
    cost: float = float("nan")  # J_i* of (11) at the solution: eq. (10) integrated plus (12), unscaled
    stage_cost: float = float("nan")  # its first interval, dt L_i (Lemma 1)


class LocalProblem:
    """Problem (11) for robots with ``n_slots`` neighbour slots.

    It holds no per-robot state besides the compiled solver: the caller passes warm starts.

    The objective is multiplied by ``COST_SCALE``: the paper's weights make it ~1e-4 with Hessian
    entries down to ~1e-6, small against the solver's default tolerances.

    Args:
        horizon: number of intervals H (Tp = Tc = H dt; the paper's is 3).
        n_slots: neighbour slots (the robot's degree).
        dt: control period [s].
        weights: cost weights and constants.
        wheel_matrix: the 3x3 matrix of eq. (6).
        wheel_limit: [m/s].
        s_dot_max: top virtual-vehicle speed [m/s].
        w_T: lambda_max of the weighted Laplacian, for (15) (reported; imposed softly with ``terminal="paper"``).
        terminal: the terminal controller and penalty (:mod:`controllers.nmpc.terminal`).
        solver: ``"ipopt"`` (warm-started interior point) or ``"gauss-newton"`` (CasADi's
            sqpmethod with the Gauss-Newton Hessian of the cost and a convex QP solver, see
            :class:`SqpOptions`, with IPOPT as fallback when it does not converge).
        max_iter: iteration cap of IPOPT.
        rk4_steps: RK4 sub-steps per interval.
        sqp: options of the Gauss-Newton SQP.
    """

    COST_SCALE = 1e3

    def __init__(
        self,
        horizon: int,
        n_slots: int,
        dt: float,
        weights: Weights,
        wheel_matrix: np.ndarray,
        wheel_limit: float,
        s_dot_max: float,
        w_T: float,
        terminal: TerminalIngredient,
        solver: str = "gauss-newton",
        max_iter: int = 50,
        rk4_steps: int = 1,
        sqp: SqpOptions | None = None,
    ):
        if solver not in SOLVERS:
            raise ValueError(f"solver: expected one of {SOLVERS}, got {solver!r}")
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon: expected a positive integer number of intervals, got {horizon!r}")
        sqp = sqp or SqpOptions()
        if sqp.qp_solver(horizon) not in QP_SOLVERS:
            raise ValueError(f"qpsol: expected one of {QP_SOLVERS} or 'auto', got {sqp.qpsol!r}")
        self.horizon, self.n_slots, self.dt, self.weights, self.sqp = horizon, n_slots, dt, weights, sqp
        self.terminal = terminal
        H, D = horizon, n_slots
        stagewise = solver == "gauss-newton" and sqp.qp_solver(H) == "hpipm"
        F = Discretisation(dt, rk4_steps).function()
        Z, U = ca.SX.sym("Z", NX, H + 1), ca.SX.sym("U", NU, H)
        self.layout = ParameterLayout(H, D)
        p, par = self.layout.symbols()
        q, u_o, KL, s_own = par["q"], par["u_o"], par["kappa_lin"], par["s_own"]
        mask, p_ij, S_nb = par["mask"], par["p_ij"], par["s_nb"]
        Qm, Rm = (ca.diag(ca.DM(w)) for w in (weights.Q, weights.R))
        M = ca.DM(wheel_matrix)

        # stage-wise ordering (z_0, u_0, z_1, ..., z_H; each stage's constraints together), the
        # layout that structure-exploiting solvers expect
        cost = 0
        first_stage = 0  # dt L_i over the first interval (Lemma 1's integral term)
        res = []  # the cost as a sum of squares, for the Gauss-Newton Hessian
        g, lbg, ubg, compat_rows = [], [], [], []
        for k in range(H + 1):
            zk = Z[:, k]
            if k > 0:  # states and the coupling term of eq. (10) over the assumed s_hat_j, nodes 1..H
                cost += dt * ca.bilin(Qm, zk[ERROR_STATE], zk[ERROR_STATE])
                cost += dt * weights.W * ca.sumsqr(mask * (zk[S] - S_nb[k, :].T + p_ij))
                res += [
                    np.sqrt(dt * np.asarray(weights.Q)) * zk[ERROR_STATE],
                    np.sqrt(dt * weights.W) * mask * (zk[S] - S_nb[k, :].T + p_ij),
                ]
                if k == 1:
                    first_stage = cost
            if k == H:
                break
            uk = U[:, k]
            cost += dt * ca.bilin(Rm, uk, uk)
            res.append(np.sqrt(dt * np.asarray(weights.R)) * uk)
            tu, tv, tw = body_motion(zk, uk, KL[:, k], q, u_o)
            # dynamics; wheel limits through eq. (6); the virtual vehicle's advance over the period
            # (what the env applies: s_dot in [0, s_dot_max] held for dt). For HPIPM the advance is
            # written with F rather than Z[S, k + 1] (equal on the dynamics) so that every row
            # involves one stage only, the block structure it needs; qrqp keeps the linear form,
            # with which the SQP converges in fewer iterations during the start-up transient
            zn = F(zk, uk, KL[:, k], q, u_o)
            advance = zn[S] - zk[S] if stagewise else Z[S, k + 1] - zk[S]
            g += [Z[:, k + 1] - zn, M @ ca.vertcat(tu, tv, tw), advance]
            lbg += [np.zeros(NX), np.full(3, -wheel_limit), [0.0]]
            ubg += [np.zeros(NX), np.full(3, wheel_limit), [s_dot_max * dt]]
            if k > 0:
                compat_rows.append(sum(len(b) for b in lbg))
                g.append(zk[S] - s_own[k])
                lbg.append([-np.inf])
                ubg.append([np.inf])
        zN = Z[:, H]
        compat_rows.append(sum(len(b) for b in lbg))
        g.append(zN[S] - s_own[H])
        lbg.append([-np.inf])
        ubg.append([np.inf])
        # the terminal ingredient (controllers/nmpc/terminal.py): the penalty V at node H, and one step
        # of the terminal controller beyond it, for the assumed trajectory of Algorithm 1 (1b)
        e_N = mask * (zN[S] - S_nb[H, :].T + p_ij)  # e_ij at node H over the neighbours' assumed s_hat_j
        u_term = ca.vertcat(*terminal.control(zN, ca.sum1(e_N), KL[:, H], q, u_o, dt, ca.cos))
        z_beyond = F(zN, u_term, KL[:, H], q, u_o)
        lam, vec = np.linalg.eigh(0.5 * terminal.P)
        root = np.sqrt(np.maximum(lam, 0.0))[:, None] * vec.T  # V's x_e part = |root x_e|^2
        c_f = terminal.formation_weight
        cost += ca.sumsqr(ca.DM(root) @ zN[ERROR_STATE]) + 0.5 * c_f * ca.sumsqr(e_N)
        res += [ca.DM(root) @ zN[ERROR_STATE], np.sqrt(0.5 * c_f) * e_N]
        true_cost = cost  # J_i of (11), what Lemma 1 and Theorem 1 speak about
        # the paper's terminal region (15): reported (controllers/nmpc/lemma.py), and imposed softly only
        # with the paper's ingredient (its left-hand side is 0 at the equilibrium, which it therefore
        # does not contain: terminal.py)
        kapN = curvature(zN[S], KL[:, H])
        n_nb = ca.fmax(ca.sum1(mask), 1.0)
        s_c = ca.sum1(mask * (S_nb[H, :].T - p_ij)) / n_nb  # where the neighbours' plans put robot i
        g15 = (
            w_T * (zN[S] - s_c) ** 2 * (ca.sum1(mask) > 0)
            + weights.P[Y_E] * zN[Y_E] * (zN[ETA] + u_o * (1 - q * kapN)) * ca.sin(zN[PHI_E])
            + weights.Q[Y_E] * zN[Y_E] ** 2
        )
        if weights.terminal == "paper":  # the paper's region, soft (as it enforces its terminal constraints)
            cost += weights.terminal_region_weight * ca.fmax(g15, 0.0) ** 2
            res.append(np.sqrt(weights.terminal_region_weight) * ca.fmax(g15, 0.0))
        cost = cost * self.COST_SCALE

        w = ca.vertcat(*[ca.vertcat(Z[:, k], U[:, k]) for k in range(H)], Z[:, H])
        g = ca.vertcat(*g)
        self.n_w, self.n_p, self.n_g = w.numel(), p.numel(), g.numel()
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        self._compat = np.array(compat_rows)
        nlp = {"x": w, "p": p, "f": cost, "g": g}
        # the true cost and its first interval, evaluated once per update on the solution
        self.cost_function = ca.Function("true_cost", [w, p], [true_cost, first_stage], ["x", "p"], ["J", "L_0"])
        # for the measured Lemma 1 check (controllers/nmpc/lemma.py), never called inside a solve: the
        # left-hand side of (15) at node H, and the constraints with their bounds
        self.terminal_region = ca.Function("terminal_region", [w, p], [g15], ["x", "p"], ["g_15"])
        self.constraints = ca.Function("constraints", [w, p], [g], ["x", "p"], ["g"])
        ipopt = ca.nlpsol("local_ocp", "ipopt", nlp, self._options(max_iter))
        # every solver reads and writes one set of numpy arrays (no DM conversions per call):
        # inputs x0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0; outputs x, f, g, lam_x, lam_g, lam_p
        self._in, self._out = arrays(ipopt, "in"), arrays(ipopt, "out")
        # bounds prepared once: each solve only writes node 0 and the compatibility rows (set before
        # any compiled solver checks itself against CasADi's on these arrays)
        self._in[2][:], self._in[3][:] = -np.inf, np.inf
        self._in[4][:], self._in[5][:] = self._lbg, self._ubg
        self.solver = Buffered(ipopt, self._in, self._out)
        self.rollout, self.s_dot_max = F, s_dot_max
        # what the compiled functions are checked on against CasADi's evaluation (codegen.compile_function)
        check = self.check_inputs() if sqp.codegen else None
        self.fast = self.rescue = None  # Buffered, or codegen.Compiled (the same interface)
        if solver == "gauss-newton":
            # SQP whose Hessian is the Gauss-Newton one of the cost, 2 J'J: positive semi-definite
            # by construction, so every QP is convex (the exact Lagrangian Hessian is not, and
            # sqpmethod with it fails on this problem). IPOPT stays as the fallback.
            r = ca.vertcat(*res) * np.sqrt(self.COST_SCALE)
            jac = ca.jacobian(r, w)
            lam_f, lam_g = ca.SX.sym("lam_f"), ca.SX.sym("lam_g", g.numel())
            hess = 2 * lam_f * ca.mtimes(jac.T, jac) + sqp.hessian_shift * ca.SX.eye(w.numel())
            hess_fn = ca.Function(
                "nlp_hess_l", [w, p, lam_f, lam_g], [hess], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"]
            )
            fast = ca.nlpsol(
                "local_ocp_gn",
                "sqpmethod",
                nlp,
                {
                    "expand": True,
                    "calc_lam_p": False,  # the multipliers of the parameters are never read (saves 10-15%)
                    "print_time": False,
                    "record_time": True,
                    "error_on_fail": False,
                    "print_header": False,
                    "print_iteration": False,
                    "print_status": False,
                    "hess_lag": hess_fn,
                    "max_iter": sqp.max_iter,
                    "tol_pr": sqp.tol_pr,
                    "tol_du": sqp.tol_du,
                    "min_step_size": sqp.min_step_size,
                    "qpsol": sqp.qp_solver(H),
                    "qpsol_options": sqp.qp_options(H),
                },
            )
            # the hand-off has no multipliers worth keeping: IPOPT from its default barrier, not
            # the warm-start settings above (which, with zero multipliers, take 10x longer)
            rescue = ca.nlpsol("local_ocp_rescue", "ipopt", nlp, self._options(max_iter, warm=False))
            self.fast, self.rescue = Buffered(fast, self._in, self._out), Buffered(rescue, self._in, self._out)
            if sqp.codegen and sqp.qp_solver(H) == "qrqp":  # the QP solver compiled bit for bit (codegen.py)
                self.fast = compile_function(fast, self._in, self._out, max_iter=sqp.max_iter, check=check) or self.fast
        self.rollout_step = Buffered(F)  # F on numpy arrays: the terminal controller's rollouts
        # after each solve, on the solver's own output and parameter arrays: the terminal
        # controller's step beyond node H, J_i and its first interval (outside the NLP, whose
        # Jacobian and QPs they would otherwise enlarge at every SQP iteration)
        post = ca.Function(
            "post", [w, p], [z_beyond, u_term, true_cost, first_stage], ["x", "p"], ["z_beyond", "u_beyond", "J", "L_0"]
        )
        self.post = Buffered(post, [self._out[0], self._in[1]])
        if sqp.codegen:
            # on the check's warm start and parameters (the post-solve evaluation's x and p)
            self.post = compile_function(post, self.post.inputs, self.post.outputs, check=check[:2]) or self.post

    def check_inputs(self) -> list[np.ndarray]:
        """The solvers' inputs (new arrays) of a representative first update, on which a compiled solver
        is checked against CasADi's evaluation (:func:`~controllers.nmpc.codegen.compile_function`: at
        zero inputs the SQP stops at iteration 0, before any QP or line search).

        The robot starts as the env's do: off its reference by the env's default start errors
        (``init_position_noise`` 0.25 m along and across, ``init_heading_noise`` 0.4 rad) and at rest,
        0.4 m (the default ``|q_i|``) beside a path of curvature 1/m changing by 0.5/m^2, its
        reference speed half ``s_dot_max`` (the env's default); every neighbour slot holds a
        trajectory ``init_s_noise`` (0.2 m) off its place in the formation (``p_ij`` -0.4 m and 0.4 m
        in turn). As on a first update: the terminal controller's rollout as the warm start, no
        multipliers, the compatibility constraint open. With the default weights the SQP runs to its
        iteration cap at horizons 2 to 5, its line searches backtracking (as most first updates of
        the default episode do), and converges after 7 iterations at horizon 1.
        """
        H, D = self.horizon, self.n_slots
        q, u_o, k_bar, dk = 0.4, 0.5 * self.s_dot_max, 1.0, 0.5
        z, u, kappa = np.zeros((NX, H + 1)), np.zeros((NU, H)), np.zeros((3, H + 1))
        z[:, 0] = (0.25, -0.25, 0.4, 0.4, -u_o * (1.0 - q * k_bar), 1.0)  # at rest: eta = -u_r
        for k in range(H + 1):
            kappa[:, k] = k_bar, dk, z[S, k]  # linearised about the warm start's arc lengths (pack_parameters)
            if k < H:
                u[:, k] = self.terminal.control(z[:, k], 0.0, kappa[:, k], q, u_o, self.dt)
                z[:, k + 1] = np.asarray(self.rollout(z[:, k], u[:, k], kappa[:, k], q, u_o)).ravel()
        p_ij = 0.4 * (-1.0) ** np.arange(1, D + 1)
        s_nb = z[S][:, None] + p_ij + 0.2  # s_i - s_j = -p_ij is the formation's
        params = self.layout.pack(q=q, u_o=u_o, kappa_lin=kappa, s_own=z[S], mask=np.ones(D), p_ij=p_ij, s_nb=s_nb)
        inputs = [a.copy() for a in self._in]  # the prepared bounds; node 0, the rest written as solve() does
        write_inputs(z[:, 0], params, z, u, np.inf, EMPTY, EMPTY, self._compat, *inputs)
        return inputs

    @staticmethod
    def _options(max_iter: int, warm: bool = True) -> dict:
        common = {"expand": True, "print_time": False, "record_time": True, "error_on_fail": False, "calc_lam_p": False}
        if not warm:
            return {**common, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": 1e-6}}
        # warm-started interior point: small initial barrier and bound pushes, so that a good guess
        # converges in 2-4 iterations
        return {
            **common,
            "ipopt": {
                "print_level": 0,
                "sb": "yes",
                "max_iter": max_iter,
                "tol": 1e-6,
                "mu_strategy": "adaptive",
                "mu_init": 1e-5,
                "warm_start_init_point": "yes",
                "warm_start_bound_push": 1e-9,
                "warm_start_mult_bound_push": 1e-9,
                "warm_start_slack_bound_push": 1e-9,
            },
        }

    def bounds(self, compatibility: float) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds of :attr:`constraints` with the compatibility rows at ``+-compatibility``."""
        lbg, ubg = self._lbg.copy(), self._ubg.copy()
        lbg[self._compat], ubg[self._compat] = -compatibility, compatibility
        return lbg, ubg

    @staticmethod
    def decision_vector(z: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The decision vector ``w`` (stage-wise ``z_0, u_0, z_1, ..., z_H``) of states ``z`` (NX, H+1) and inputs ``u`` (NU, H)."""
        return np.concatenate([np.concatenate([z[:, :-1], u]).T.ravel(), z[:, -1]])

    def parameters(
        self,
        q: float,
        u_o: float,
        kappa_lin: np.ndarray,
        s_own: np.ndarray,
        mask: np.ndarray,
        p_ij: np.ndarray,
        s_nb: np.ndarray,
    ) -> np.ndarray:
        """Pack the parameter vector (``kappa_lin`` (3, H+1), ``s_nb`` (H+1, D)) by :class:`ParameterLayout`.

        The policy's arrays (of these shapes, as numpy arrays) go straight into place; anything
        else through :meth:`ParameterLayout.pack`, which checks every field by name.
        """
        H1, D = self.horizon + 1, self.n_slots
        arrays = (kappa_lin, s_own, mask, p_ij, s_nb)
        shapes = ((3, H1), (H1,), (D,), (D,), (H1, D))
        if not all(isinstance(a, np.ndarray) and a.shape == shape for a, shape in zip(arrays, shapes)):
            return self.layout.pack(q=q, u_o=u_o, kappa_lin=kappa_lin, s_own=s_own, mask=mask, p_ij=p_ij, s_nb=s_nb)
        # column-major, as ParameterLayout.pack: the transposes' rows
        return np.concatenate([(q, u_o), kappa_lin.T.ravel(), s_own, mask, p_ij, s_nb.T.ravel()]).astype(np.float64)

    def _run(self, solver: Buffered) -> dict | None:
        """Run one solver on the input arrays: its statistics, or ``None`` if it raised."""
        try:
            solver()
        except Exception:  # a CasADi error inside the solver
            return None
        return solver.stats()

    def _run_chain(self) -> tuple[int, dict, bool]:
        """The solver chain on the prepared inputs: ``(iterations, last stats, rescued)``.

        IPOPT alone; or the SQP, and if it does not converge IPOPT warm-started from the SQP's last
        iterate and multipliers (close to the solution after its iteration cap: 2-5 iterations),
        and if that fails too IPOPT from a cold start at the original warm start.
        """
        if self.fast is None:
            self.solver()  # IPOPT alone: its errors are the caller's
            stats = self.solver.stats()
            return int(stats.get("iter_count", 0)), stats, False
        w0, lam_x0, lam_g0 = self._in[0], self._in[6], self._in[7]
        guess = w0.copy()
        stats = self._run(self.fast)
        iterations = int(stats.get("iter_count", 0)) if stats else 0
        if stats is not None and stats.get("success", False):
            return iterations, stats, False
        x, _, _, lam_x, lam_g, _ = self._out
        if stats is not None and np.isfinite(x.sum() + lam_x.sum() + lam_g.sum()):
            w0[:], lam_x0[:], lam_g0[:] = x, lam_x, lam_g
            stats = self._run(self.solver)
            iterations += int(stats.get("iter_count", 0)) if stats else 0
            if stats is not None and stats.get("success", False):
                return iterations, stats, True
        # from a cold start: IPOPT's default barrier, no multipliers (the warm-start settings with
        # zero multipliers take 10x longer)
        w0[:], lam_x0[:], lam_g0[:] = guess, 0.0, 0.0
        self.rescue()  # raises if this last solver raises
        stats = self.rescue.stats()
        return iterations + int(stats.get("iter_count", 0)), stats, True

    def solve(
        self,
        z0: np.ndarray,
        params: np.ndarray,
        guess_z: np.ndarray,
        guess_u: np.ndarray,
        compatibility: float,
        lam: tuple = (),
    ) -> Solution:
        """Solve from the measured state ``z0`` with a warm start; ``compatibility = inf`` opens it.

        ``lam`` are multipliers of an earlier solve by the same (fast) solver; none: zeros.
        """
        lam_x, lam_g = lam if lam else (EMPTY, EMPTY)
        # the solvers' input arrays, written in place: node 0 fixed at the measured x_e(t_k)
        write_inputs(z0, params, guess_z, guess_u, compatibility, lam_x, lam_g, self._compat, *self._in)
        start = time.perf_counter()
        iterations, stats, rescued = self._run_chain()
        status = str(stats.get("return_status", ""))
        seconds = time.perf_counter() - start
        z_next, u_next, cost, stage_cost = self.post()
        x, _, _, lam_x, lam_g, _ = self._out  # overwritten by the next solve: copied
        H1 = self.horizon + 1
        w, z, u, lx, lg = (
            np.empty(self.n_w),
            np.empty((NX, H1)),
            np.empty((NU, H1 - 1)),
            np.empty(self.n_w),
            np.empty(self.n_g),
        )
        tail = np.empty((NX, 2)), np.empty((NU, 1))
        finite = read_solution(x, lam_x, lam_g, z_next, u_next, w, z, u, lx, lg, *tail)
        ok = bool(stats.get("success", False)) and finite
        return Solution(
            z, u, ok, iterations, seconds, status, (lx, lg), tail, rescued, w, float(cost[0]), float(stage_cost[0])
        )
