"""Lemma 1 along a recorded closed loop, with measured terms (Sec. III-B, the proof of Lemma 1).

For every update ``k >= 1`` (the compatibility constraint holds from the second update on) and
every robot, the rise of its optimal cost telescopes exactly into the proof's terms:

``J_i*(t_{k+1}) - J_i*(t_k) = suboptimality + mismatch - stage + coupling + terminal``

- ``suboptimality = J_i*(t_{k+1}) - J_i(candidate from the measured state)``: the proof's feasible
  candidate, the shifted plan ``u_i*(.; t_k)`` on ``[t_{k+1}, t_k + Tp]`` followed by one step of
  the terminal controller (:mod:`controllers.nmpc.terminal`), rolled out from the state the update
  at ``t_{k+1}`` started from through its prediction model. ``<= 0`` if the solver is optimal and the
  candidate feasible (its feasibility is checked against every constraint of (11) and recorded);
- ``mismatch = J_i(candidate from the measured state) - J_i(candidate from the planned state
  x_i*(t_{k+1}; t_k))``: zero if the applied action carries the robot exactly along its plan;
- ``stage``: ``dt L_i`` of the plan's first interval (rectangle rule, as in (11)), the lemma's
  integral;
- ``coupling``: ``sum_j W [(s_i* - s_j* + p_ij)^2 - (s_i* - s_hat_j + p_ij)^2]`` over the nodes in
  ``[t_{k+1}, t_k + Tp]``, ``s_j*`` being what neighbour ``j`` sent at ``t_{k+1}`` and ``s_hat_j``
  what it had sent at ``t_k`` (the trajectories actually exchanged), plus the same change of the
  terminal penalty's formation part ``c/2 sum_j e_ij^2`` at ``t_k + Tp``
  (:mod:`controllers.nmpc.terminal`): the term the proof bounds by ``delta^2 xi``;
- ``terminal = V(x_i(t_{k+1} + Tp)) - V(x_i*(t_k + Tp)) + dt L_i`` on the tail interval (both ``V``
  over the neighbours' trajectories sent at ``t_{k+1}``), the terms (13) makes non-positive: the
  default ingredient is designed so that their sum over the team is, for the team linearised at the
  formation; the paper's only inside its region (15).

The proof's inequality is ``rise <= -stage + coupling`` for ``J_Sigma*`` of eq. (16) (the sums over
the robots), i.e. ``suboptimality + mismatch + terminal <= 0``. ``residual`` is the difference
between the telescoped sum and the directly evaluated ``J(candidate from the planned state) -
J*(t_k)`` (floating-point rounding only: it checks the decomposition).

``xi`` of eq. (17) is evaluated twice: with the illustrative ``rho_max = 1`` of
:func:`~controllers.nmpc.stability.check_stability_conditions`, and with the smallest ``rho_max`` for
which the proof's step ``|-2 (s_i* + p_ij) + s_j* + s_hat_j| <= 4 rho_max`` holds on the recorded
trajectories (``kappa`` the compatibility constraint's, ``W Tp`` of (17) extended by ``c/2`` for the
terminal penalty's formation part).

The applied action against the plan (``pose_error``, ``phi_error``, ``eta_error``) compares the
env's measurement at ``t_{k+1}`` with the plan's node 1; the update itself starts from the commanded
``phi_e`` and ``eta`` where the robot arrived on the plan's pose
(:meth:`~controllers.nmpc.policy.DistributedNMPC._commanded`), so ``mismatch`` is then 0 up to the
curvature's linearisation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.nmpc.model import ERROR_STATE, ETA, PHI_E, THETA_E, X_E, Y_E, S
from formation_env.core.model.kinematics import wrap_angle

# [same units as J] slack for floating-point rounding in "rise <= -stage + coupling" (the costs are
# evaluated exact to ~1e-18). Once the formation has settled J_Sigma* sits at the solvers' rounding,
# 1e-16 to 1e-14, where no term can exceed it: only updates with J_Sigma* above RESOLVED can be
# found outside (``LemmaCheck.resolved``)
TOLERANCE = 1e-12
RESOLVED = 10 * TOLERANCE
# [constraint units: m, m/s] a candidate violating a constraint of (11) by at most this is feasible
# (the solvers' own primal tolerance is 1e-5)
FEASIBILITY_TOLERANCE = 1e-6


@dataclass
class UpdateRecord:
    """What one robot's update leaves for the check (references to the update's own arrays, no copies)."""

    episode: int  # episodes since the policy was built (reset() starts a new one)
    step: int  # control step k of t_k
    z0: np.ndarray  # the measured state x_i,e(t_k) the solve started from
    params: np.ndarray  # the parameter vector of its problem (11): messages, curvature, spacing
    z: np.ndarray  # the plan x_i*(.; t_k), (NX, H + 1)
    u: np.ndarray  # u_i*(.; t_k), (NU, H)
    tail: tuple[np.ndarray, np.ndarray]  # the terminal controller's step beyond node H
    cost: float  # J_i*(t_k) (nan where the solve failed)
    stage: float  # dt L_i of the first interval
    success: bool
    compatibility: float  # the compatibility constraint's bound dt^2 kappa (inf on the first update)
    measured: np.ndarray  # the env's measurement at t_k (z0 differs in phi_e, eta where they are the commanded ones)


@dataclass
class Lemma1Check:
    """Lemma 1 checked with measured terms, per update ``k`` from the second on (see the module docstring).

    The per-update arrays are sums over the robots (``J_Sigma*`` and its terms), one entry per
    update pair ``(t_k, t_{k+1})`` in which every robot solved successfully at both times.
    """

    steps: np.ndarray  # k
    j_sigma: np.ndarray  # J_Sigma*(t_k)
    rise: np.ndarray  # J_Sigma*(t_{k+1}) - J_Sigma*(t_k)
    stage: np.ndarray  # sum_i dt L_i over [t_k, t_{k+1}]
    coupling: np.ndarray  # the realised coupling change over [t_{k+1}, t_k + Tp]
    terminal: np.ndarray  # V change plus the tail interval's stage cost
    suboptimality: np.ndarray  # J* minus the feasible candidate's cost, both at t_{k+1}
    mismatch: np.ndarray  # the candidate from the measured state minus from the planned state
    residual: np.ndarray  # rounding of the decomposition (should be ~1e-18)
    candidate_feasible: np.ndarray  # bool: every robot's candidate satisfies the constraints of (11)
    # the applied action against the plan: the largest |measured - planned| at t_{k+1} over the robots
    pose_error: np.ndarray  # [m or rad] of x_e, y_e, theta_e
    phi_error: np.ndarray  # [rad] of the direction of motion phi_e
    eta_error: np.ndarray  # [m/s] of the speed error eta
    # the terminal region (15) at each robot-update of the check (plans at t_k)
    g15: np.ndarray  # left-hand side of (15) at the plan's node H, (updates, robots); (15) asks < 0
    dt: float
    kappa: float  # of the compatibility constraint |s - s_hat| <= dt^2 kappa
    xi: float  # eq. (17) with the illustrative rho_max = 1
    xi_measured: float  # eq. (17) with rho_measured
    rho_measured: float  # smallest rho_max of the proof's step on the recorded trajectories
    kappa_realised: float  # max |s_j* - s_hat_j| / dt^2 over the exchanged trajectories
    deviation_max: float  # max |x_e| entry and |s_i - s_j + p_ij| / 2 of the plans: Assumption 2's rho_max (inf-norm)
    per_robot: dict[str, np.ndarray] = field(default_factory=dict, repr=False)  # each term, (updates, robots)

    @property
    def slack(self) -> np.ndarray:
        """``-stage + coupling - rise``: >= 0 where the proof's inequality holds."""
        return -self.stage + self.coupling - self.rise

    @property
    def outside(self) -> np.ndarray:
        """Updates where ``rise > -stage + coupling`` (beyond :data:`TOLERANCE`)."""
        return self.slack < -TOLERANCE

    @property
    def bound(self) -> float:
        """``delta^2 xi`` with the illustrative ``rho_max = 1`` (the former check's bound)."""
        return self.dt**2 * self.xi

    @property
    def resolved(self) -> np.ndarray:
        """Updates whose ``J_Sigma*(t_k)`` is above :data:`RESOLVED`: where the check can tell a violation
        from rounding."""
        return self.j_sigma > RESOLVED

    def summary(self) -> dict[str, Any]:
        """Counts and extremes (JSON-friendly)."""
        n = len(self.rise)
        out = self.outside
        share = float(out.mean()) if n else 0.0
        slack = self.slack
        rel = -slack[out] / np.maximum(self.j_sigma[out], 1e-300)
        g15 = self.g15
        return {
            "updates_checked": n,
            "outside": int(out.sum()),
            "outside_share": share,
            "resolved": int(self.resolved.sum()),
            "outside_resolved": int((out & self.resolved).sum()),
            "outside_median_of_j_sigma": float(np.median(rel)) if rel.size else 0.0,
            "rises": int(np.sum(self.rise > 0)),
            "max_rise": float(self.rise.max()) if n else 0.0,
            "candidate_infeasible": int(np.sum(~self.candidate_feasible)),
            "suboptimality_positive": int(np.sum(self.suboptimality > TOLERANCE)),
            "suboptimality_max": float(self.suboptimality.max()) if n else 0.0,
            "mismatch_max": float(np.abs(self.mismatch).max()) if n else 0.0,
            "terminal_positive": int(np.sum(self.terminal > TOLERANCE)),
            "terminal_max": float(self.terminal.max()) if n else 0.0,
            "coupling_max": float(self.coupling.max()) if n else 0.0,
            "residual_max": float(np.abs(self.residual).max()) if n else 0.0,
            "pose_error_max": float(self.pose_error.max()) if n else 0.0,
            "phi_error_max": float(self.phi_error.max()) if n else 0.0,
            "eta_error_max": float(self.eta_error.max()) if n else 0.0,
            "terminal_region_outside": int(np.sum(g15 >= 0.0)),
            "robot_updates": int(g15.size),
            "xi": self.xi,
            "bound": self.bound,
            "beyond_bound": int(np.sum(self.rise > self.bound)),
            "xi_measured": self.xi_measured,
            "bound_measured": self.dt**2 * self.xi_measured,
            "beyond_bound_measured": int(np.sum(self.rise > self.dt**2 * self.xi_measured)),
            "rho_measured": self.rho_measured,
            "kappa": self.kappa,
            "kappa_realised": self.kappa_realised,
            "deviation_max": self.deviation_max,
        }

    def __str__(self) -> str:
        s = self.summary()
        return (
            f"Lemma 1 (measured): rise <= -stage + coupling fails in {s['outside']} of {s['updates_checked']} updates "
            f"({100 * s['outside_share']:.1f}%; {s['outside_resolved']} of the {s['resolved']} with J_Sigma* above "
            f"{RESOLVED:g}); suboptimality > 0 in {s['suboptimality_positive']}, candidate "
            f"infeasible in {s['candidate_infeasible']}, terminal term > 0 in {s['terminal_positive']} (max "
            f"{s['terminal_max']:.3g}), |mismatch| <= {s['mismatch_max']:.3g}; coupling <= {s['coupling_max']:.3g} "
            f"against delta^2 xi = {s['bound_measured']:.3g} measured (rho = {s['rho_measured']:.3g}) and "
            f"{s['bound']:.3g} illustrative (rho_max = 1); (15) violated in {s['terminal_region_outside']} of "
            f"{s['robot_updates']} robot-updates; the applied action vs the plan: pose {s['pose_error_max']:.2g}, "
            f"phi_e {s['phi_error_max']:.2g} rad, eta {s['eta_error_max']:.2g} m/s"
        )


def _unpack(layout: Any, p: np.ndarray) -> dict[str, np.ndarray]:
    """The fields of the parameter vector ``p`` (column-major, as :class:`ParameterLayout` packs them)."""
    out, start = {}, 0
    for name, (r, c) in layout.fields:
        out[name] = p[start : start + r * c].reshape((r, c), order="F")
        start += r * c
    return out


def robot_terms(policy: Any, r: Any, a: UpdateRecord, b: UpdateRecord) -> dict[str, float]:
    """Robot ``r``'s terms of the chain from its update ``a`` at ``t_k`` to ``b`` at ``t_{k+1}``."""
    prob, dt, w = r.problem, policy.dt, policy.weights
    H = prob.horizon
    P0, P1 = _unpack(prob.layout, a.params), _unpack(prob.layout, b.params)
    Q, R = (np.asarray(v, dtype=np.float64) for v in (w.Q, w.R))
    # the candidate of the proof from the planned state: the plan from node 1 on, its terminal step
    zc = np.concatenate([a.z[:, 1:], a.tail[0][:, 1:]], axis=1)
    uc = np.concatenate([a.u[:, 1:], a.tail[1]], axis=1)
    ds = b.z0[S] - zc[S, 0]
    if policy.path.closed:  # the measured s has wrapped while the plan runs on past L: a whole lap
        zc[S] += ds - policy.path.wrap_difference(np.asarray(ds))
    # ... and from the measured state, through the prediction model of the update at t_{k+1}
    zm = np.empty_like(zc)
    zm[:, 0] = b.z0
    F = prob.rollout
    for n in range(H):
        zm[:, n + 1] = np.asarray(F(zm[:, n], uc[:, n], P1["kappa_lin"][:, n], P1["q"][0, 0], P1["u_o"][0, 0])).ravel()
    J = lambda z, u: float(prob.cost_function(prob.decision_vector(z, u), b.params)[0])  # noqa: E731
    j_plan, j_meas = J(zc, uc), J(zm, uc)
    g = np.asarray(prob.constraints(prob.decision_vector(zm, uc), b.params)).ravel()
    lbg, ubg = prob.bounds(b.compatibility)
    feasible = bool(np.all(g >= lbg - FEASIBILITY_TOLERANCE) and np.all(g <= ubg + FEASIBILITY_TOLERANCE))
    # coupling change over the nodes of [t_{k+1}, t_k + Tp]: plan node n is the candidate's node n - 1
    m0, m1, p0, p1 = P0["mask"][:, 0], P1["mask"][:, 0], P0["p_ij"][:, 0], P1["p_ij"][:, 0]
    s_i = a.z[S, 2:]  # (H - 1,) s_i* on those nodes (zc[S, 1:H] moved by a lap at most)
    new = m1 * (zc[S, 1:H, None] - P1["s_nb"][1:H] + p1) ** 2
    old = m0 * (s_i[:, None] - P0["s_nb"][2:] + p0) ** 2
    coupling = dt * w.W * float(np.sum(new) - np.sum(old))
    # what the proof's step bounds: (s_j* - s_hat_j) (-2 (s_i* + p_ij) + s_j* + s_hat_j), on slots used at both
    both = (m0 * m1) > 0
    s_star, s_hat = P1["s_nb"][1:H] - (zc[S, 1:H, None] - s_i[:, None]), P0["s_nb"][2:]  # s_j* in t_k's frame
    diff = (s_star - s_hat)[:, both]
    spread = (-2.0 * (s_i[:, None] + p0) + s_star + s_hat)[:, both]
    # the terminal penalty's formation part at the old end (node H): over what the neighbours sent at
    # t_k (in J*(t_k)) and at t_{k+1} (their plans' ends); its change is a realised coupling change
    V = policy.terminal.penalty
    e_old = m0 * (a.z[S, H] - P0["s_nb"][H] + p0)
    e_new = m1 * (zc[S, H - 1] - P1["s_nb"][H - 1] + p1)
    e_tail = m1 * (zc[S, H] - P1["s_nb"][H] + p1)
    x_tail, x_end = zc[ERROR_STATE, H], a.z[ERROR_STATE, H]
    coupling += V(x_end, e_new) - V(x_end, e_old)
    # the tail interval and the terminal penalty V
    terminal = dt * float(R @ uc[:, H - 1] ** 2 + Q @ x_tail**2 + w.W * e_tail @ e_tail)
    terminal += V(x_tail, e_tail) - V(x_end, e_new)
    g15 = float(prob.terminal_region(prob.decision_vector(a.z, a.u), a.params))
    m = b.measured  # the env's measurement at t_{k+1} against the plan's node 1
    deviation = max(np.abs(a.z[ERROR_STATE]).max(), np.abs(m0 * (a.z[S, :, None] - P0["s_nb"] + p0)).max() / 2)
    return {
        "rise": b.cost - a.cost,
        "stage": a.stage,
        "coupling": coupling,
        "terminal": terminal,
        "suboptimality": b.cost - j_meas,
        "mismatch": j_meas - j_plan,
        "residual": (j_plan - a.cost) - (-a.stage + coupling + terminal),
        "feasible": feasible,
        "pose_error": float(np.abs([m[X_E] - a.z[X_E, 1], m[Y_E] - a.z[Y_E, 1], m[THETA_E] - a.z[THETA_E, 1]]).max()),
        "phi_error": float(abs(wrap_angle(m[PHI_E] - a.z[PHI_E, 1]))),
        "eta_error": float(abs(m[ETA] - a.z[ETA, 1])),
        "g15": g15,
        "diff_max": float(np.abs(diff).max()) if diff.size else 0.0,
        "spread_max": float(np.abs(spread).max()) if spread.size else 0.0,
        "deviation": float(deviation),
    }


def check_lemma1(policy: Any) -> Lemma1Check:
    """:class:`Lemma1Check` of ``policy`` (a :class:`~controllers.nmpc.policy.DistributedNMPC`) over its records."""
    robots = policy.robots
    by_step = [{(rec.episode, rec.step): rec for rec in r.history} for r in robots]
    steps = sorted(set.intersection(*(set(d) for d in by_step))) if robots else []
    rows, kept = [], []
    for e, k in steps:
        if k < 1 or any((e, k + 1) not in d for d in by_step):
            continue
        pairs = [(d[e, k], d[e, k + 1]) for d in by_step]
        if not all(a.success and b.success for a, b in pairs):
            continue
        rows.append([robot_terms(policy, r, a, b) for r, (a, b) in zip(robots, pairs)])
        kept.append((e, k))
    names = ("rise", "stage", "coupling", "terminal", "suboptimality", "mismatch", "residual")
    per_robot = {n: np.array([[t[n] for t in row] for row in rows]).reshape(len(rows), len(robots)) for n in names}
    per_robot["g15"] = np.array([[t["g15"] for t in row] for row in rows]).reshape(len(rows), len(robots))
    worst = lambda n: np.array([max(t[n] for t in row) for row in rows])  # noqa: E731
    every = lambda n: np.array([max((t[n] for row in rows for t in row), default=0.0)])[0]  # noqa: E731
    graph = policy.config.graph
    dt, kappa, W = policy.dt, policy.weights.kappa, policy.weights.W
    tp = policy.horizon * dt
    rho = every("spread_max") / 4.0
    # eq. (17) with rho measured, and the terminal penalty's formation part (weight c/2 at node H) next to W Tp
    c_f = policy.terminal.formation_weight
    xi_measured = kappa * 4.0 * rho * 2.0 * len(graph.edges) * (W * tp + 0.5 * c_f)
    sums = {n: per_robot[n].sum(axis=1) for n in names}
    return Lemma1Check(
        steps=np.array([k for _, k in kept], dtype=int),
        j_sigma=np.array([sum(d[ek].cost for d in by_step) for ek in kept]),
        rise=sums["rise"],
        stage=sums["stage"],
        coupling=sums["coupling"],
        terminal=sums["terminal"],
        suboptimality=sums["suboptimality"],
        mismatch=sums["mismatch"],
        residual=sums["residual"],
        candidate_feasible=np.array([all(t["feasible"] for t in row) for row in rows], dtype=bool),
        pose_error=worst("pose_error") if rows else np.zeros(0),
        phi_error=worst("phi_error") if rows else np.zeros(0),
        eta_error=worst("eta_error") if rows else np.zeros(0),
        g15=per_robot["g15"],
        dt=dt,
        kappa=kappa,
        xi=policy.xi,
        xi_measured=float(xi_measured),
        rho_measured=float(rho),
        kappa_realised=float(every("diff_max") / dt**2),
        deviation_max=float(every("deviation")),
        per_robot=per_robot,
    )
