"""The distributed NMPC of Algorithm 1 as a policy over the env's own observation and action dicts.

Each robot ``i`` keeps its own controller state (last plan, warm start, statistics) and solves
its own problem (11) from ``observations["robot_i"]`` and the assumed trajectories its graph
neighbours sent over the :class:`~controllers.nmpc.network.Network`. Static knowledge (the path
map, its offset ``q_i``, the spacings ``p_ij`` of its edges, limits) comes from the env's config,
as it would be configured on a real robot; the env's internal state is never read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.base import env_config
from controllers.nmpc.checks import check_policy_options
from controllers.nmpc.model import NU, NX, terminal_control
from controllers.nmpc.network import Message, Network, align
from controllers.nmpc.problem import LocalProblem, Solution, Weights
from controllers.nmpc.workers import SolverPool
from formation_env.core.kinematics import WheelGeometry, wrap_angle

AUTO_GN_HORIZON = 5  # solver="auto": Gauss-Newton SQP up to this horizon, IPOPT beyond


@dataclass
class RobotState:
    """What robot ``i`` remembers between updates."""

    index: int
    neighbours: list[int]
    spacing: list[float]  # p_ij towards each neighbour
    q: float
    problem: LocalProblem
    plan: Solution | None = None
    plan_step: int = -1  # control step at which ``plan`` starts
    own: Message | None = None  # the assumed trajectory it last sent
    tail: tuple[np.ndarray, np.ndarray] | None = None  # terminal-controller step beyond ``plan``
    solve_ms: list[float] = field(default_factory=list)
    iterations: list[int] = field(default_factory=list)
    failures: int = 0
    rescues: int = 0  # fast-solver failures that IPOPT recovered
    saturations: int = 0


class DistributedNMPC:
    """Distributed NMPC (Kanjanawanishkul and Zell, Sec. III, Algorithm 1).

    Args:
        env: the formation env (parallel env, Gymnasium view or wrapper) it will drive.
        horizon: intervals H of the prediction horizon; Tp = Tc = H dt (the paper: 3).
        solver: ``"gauss-newton"`` (Gauss-Newton SQP, IPOPT as its fallback), ``"ipopt"`` (IPOPT
            alone), or ``"auto"`` (the default): Gauss-Newton up to ``AUTO_GN_HORIZON`` intervals,
            where it is 4x faster than IPOPT, and IPOPT beyond, where the SQP stops converging
            (``benchmarks/bench_nmpc.py`` measures both).
        weights: :class:`~controllers.nmpc.problem.Weights` (default: the paper's Sec. IV values).
        network: the communication :class:`Network` (default: perfect, immediate delivery).
        max_iter: solver iteration cap per update.
        rk4_steps: RK4 sub-steps per interval of the prediction model.
        workers: solve the robots' problems in this many processes, in parallel as on separate
            robots (0: one after another in this process). Call :meth:`close` when done.
    """

    def __init__(self, env: Any, horizon: int = 3, solver: str = "auto", weights: Weights | None = None,
                 network: Network | None = None, max_iter: int = 50, rk4_steps: int = 1, workers: int = 0):  # fmt: skip
        cfg = env_config(env)
        horizon, max_iter, rk4_steps, workers = check_policy_options(cfg, horizon, solver, weights, network, max_iter,
                                                                     rk4_steps, workers)  # fmt: skip
        if solver == "auto":
            solver = "gauss-newton" if isinstance(horizon, int) and horizon <= AUTO_GN_HORIZON else "ipopt"
        self.solver = solver
        self.config, self.path = cfg, cfg.resolved_path
        self.weights = weights or Weights()
        self.horizon, self.dt = horizon, cfg.dt
        graph = cfg.graph
        self.network = network or Network(graph.neighbours)
        self.geometry = WheelGeometry(cfg.wheel_alpha, cfg.wheel_base, cfg.wheel_speed_limit)
        self.agents = [f"robot_{i}" for i in range(cfg.n_robots)]
        w_T = float(np.linalg.eigvalsh(graph.laplacian(self.weights.W))[-1]) if graph.edges else 0.0
        p = {(i, j): pij for i, j, pij in graph.edges} | {(j, i): -pij for i, j, pij in graph.edges}
        self.robots = []
        specs = {}
        for i, nbrs in enumerate(graph.neighbours):  # one solver per robot, built once
            specs[i] = dict(horizon=horizon, n_slots=max(len(nbrs), 1), dt=cfg.dt, weights=self.weights,
                            wheel_matrix=self.geometry.matrix, wheel_limit=cfg.wheel_speed_limit,
                            s_dot_max=cfg.virtual_speed_limit, w_T=w_T, solver=solver, max_iter=max_iter,
                            rk4_steps=rk4_steps)  # fmt: skip
            problem = LocalProblem(**specs[i])
            self.robots.append(RobotState(i, list(nbrs), [p[(i, j)] for j in nbrs], cfg.offsets[i], problem))
        self._pool = SolverPool(specs, workers) if workers != 0 else None
        self._step = 0

    # ------------------------------------------------------------------ policy interface
    def reset(self, seed: int | None = None) -> None:
        """Forget plans and messages (statistics are kept; see :meth:`clear_stats`)."""
        self.network.reset(seed)
        for r in self.robots:
            r.plan, r.plan_step, r.own, r.tail = None, -1, None, None
        self._step = 0

    def clear_stats(self) -> None:
        for r in self.robots:
            r.solve_ms.clear()
            r.iterations.clear()
            r.failures = r.rescues = r.saturations = 0

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        k = self._step
        live = [r for r in self.robots if self.agents[r.index] in observations]
        z0 = {r.index: self._measure(observations[self.agents[r.index]]) for r in live}
        if k == 0:  # initialisation: assumed trajectories from the terminal controller, sent before solving
            for r in live:
                guess_z, _ = self._terminal_rollout(z0[r.index], r.q)
                r.own = Message(r.index, 0, guess_z[5].copy())
                self.network.send(r.own, now=0)
        self.network.deliver(now=k)
        requests = {r.index: self._request(r, z0[r.index], k) for r in live}  # 2a: measure, prepare
        solutions = self._solve({i: req[0] for i, req in requests.items()})  # 2b: solve (11)
        actions, outgoing = {}, []
        for r in live:
            plan = self._accept(r, z0[r.index], k, solutions[r.index], *requests[r.index][1])
            actions[self.agents[r.index]] = self._action(r, plan)
            # Algorithm 1, 1b: the remaining plan, extended by the terminal controller (kept: it is
            # also the tail of the next warm start)
            r.tail = plan.tail if plan.tail is not None else self._terminal_rollout(plan.z[:, -1], r.q, steps=1)
            r.own = Message(r.index, k + 1, np.concatenate([plan.z[5, 1:], r.tail[0][5, 1:]]))
            outgoing.append(r.own)
        for msg in outgoing:  # 1c: transmit after every robot has solved (all use the same round)
            self.network.send(msg, now=k)
        self._step += 1
        return actions

    # ------------------------------------------------------------------ one robot's update
    def _measure(self, obs: np.ndarray) -> np.ndarray:
        """State ``(x_e, y_e, phi_e, theta_e, eta, s)`` from the robot's own observation."""
        o = np.asarray(obs, dtype=np.float64)
        return np.array([o[0], o[1], o[2], o[3], o[4], o[7] * self.path.length])

    def _request(self, r: RobotState, z0: np.ndarray, k: int) -> tuple[tuple, tuple[np.ndarray, np.ndarray]]:
        """Arguments of robot ``r``'s solve (from its measurement and messages), and its warm start."""
        H, prob = self.horizon, r.problem
        guess_z, guess_u = self._warm_start(r, z0, k)
        # neighbours' assumed trajectories, on this step's grid and unwrapped next to s_i
        mask, p_ij, s_nb = np.zeros(prob.n_slots), np.zeros(prob.n_slots), np.zeros((H + 1, prob.n_slots))
        inbox = self.network.inbox(r.index)
        for slot, (j, pij) in enumerate(zip(r.neighbours, r.spacing)):
            if j in inbox:
                s_j = align(inbox[j], k, H, self.config.speed * self.dt)
                mask[slot], p_ij[slot], s_nb[:, slot] = 1.0, pij, self._unwrap(s_j, z0[5])
        s_own = self._unwrap(align(r.own, k, H, self.config.speed * self.dt), z0[5]) if r.own else guess_z[5]
        params = prob.parameters(r.q, self.config.speed, self._kappa_lin(guess_z[5]), s_own, mask, p_ij, s_nb)
        compat = self.dt**2 * self.weights.kappa if k > 0 else np.inf  # from the second update on
        lam = r.plan.lam if r.plan is not None and r.plan.success else ()
        return (z0, params, guess_z, guess_u, compat, lam), (guess_z, guess_u)

    def _solve(self, requests: dict[int, tuple]) -> dict[int, Solution | None]:
        """Every robot's solve, in worker processes if configured; ``None`` marks a solver exception."""
        if self._pool is not None:
            return self._pool.solve(requests)
        out: dict[int, Solution | None] = {}
        for i, args in requests.items():
            try:
                out[i] = self.robots[i].problem.solve(*args)
            except RuntimeError:  # CasADi errors: never raise inside an episode
                out[i] = None
        return out

    def _accept(self, r: RobotState, z0: np.ndarray, k: int, sol: Solution | None, guess_z: np.ndarray,
                guess_u: np.ndarray) -> Solution:  # fmt: skip
        """Book-keep a solve; on failure fall back to the shifted previous plan, else the terminal controller."""
        if sol is None:
            sol = Solution(guess_z, guess_u, False, 0, 0.0, "exception")
        r.solve_ms.append(1e3 * sol.seconds)
        r.iterations.append(sol.iterations)
        r.rescues += sol.rescued
        if not sol.success:
            r.failures += 1
            if not (np.all(np.isfinite(guess_z)) and np.all(np.isfinite(guess_u))):
                guess_z, guess_u = self._terminal_rollout(z0, r.q)
            sol = Solution(guess_z, guess_u, False, sol.iterations, sol.seconds, sol.status)
        r.plan, r.plan_step = sol, k
        return sol

    def close(self) -> None:
        """Stop the worker processes (if any)."""
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # interpreter shutdown: nothing left to clean
            pass

    def _warm_start(self, r: RobotState, z0: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The previous plan shifted by the steps since it was made, else a terminal-controller rollout."""
        H = self.horizon
        if r.plan is not None and 0 < k - r.plan_step < H:
            shift = k - r.plan_step
            if shift == 1 and r.tail is not None:
                tail_z, tail_u = r.tail
            else:
                tail_z, tail_u = self._terminal_rollout(r.plan.z[:, -1], r.q, steps=shift)
            z = np.hstack([r.plan.z[:, shift:], tail_z[:, 1:]])
            u = np.hstack([r.plan.u[:, shift:], tail_u])
            # move the whole plan next to the measurement: on a closed path this is a whole lap
            # where the measured s has wrapped (to ~0) but the plan's nodes run on past L
            z[5] += z0[5] - z[5, 0]
            z[:, 0] = z0
            return z, u
        return self._terminal_rollout(z0, r.q)

    def _terminal_rollout(self, z0: np.ndarray, q: float, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """States and inputs of the terminal controller u^L = -K x_e from ``z0`` over ``steps`` intervals."""
        steps = self.horizon if steps is None else steps
        z, u = np.zeros((NX, steps + 1)), np.zeros((NU, steps))
        z[:, 0] = z0
        F = self.robots[0].problem.rollout
        for k in range(steps):
            u[:, k] = terminal_control(z[:, k], self.weights.K)
            z[:, k + 1] = np.asarray(
                F(z[:, k], u[:, k], self._kappa_lin(z[5:6, k])[:, 0], q, self.config.speed)
            ).ravel()
        return z, u

    def _kappa_lin(self, s: np.ndarray) -> np.ndarray:
        """``(k_bar, dk/ds, s_bar)`` at arc lengths ``s``, shaped ``(3, len(s))``."""
        h = 1e-3
        k = self.path.curvature(np.concatenate([s, s - h, s + h]))
        n = len(s)
        return np.stack([k[:n], (k[2 * n :] - k[n : 2 * n]) / (2 * h), s])

    def _unwrap(self, s: np.ndarray, s_ref: float) -> np.ndarray:
        return s_ref + self.path.wrap_difference(np.asarray(s) - s_ref) if self.path.closed else np.asarray(s)

    # ------------------------------------------------------------------ plan -> env action
    def _pose(self, z: np.ndarray, q: float) -> np.ndarray:
        """World pose of a robot in error state ``z`` (its own localisation on the known path)."""
        x_p, y_p, th_p, _ = self.path.evaluate(z[5])
        c, s = np.cos(th_p), np.sin(th_p)
        x_r, y_r = x_p - q * s, y_p + q * c  # eq. (1)
        return np.array([x_r + c * z[0] - s * z[1], y_r + s * z[0] + c * z[1], th_p + z[3]])

    def _action(self, r: RobotState, plan: Solution) -> np.ndarray:
        """Constant wheel speeds that carry the robot from node 0 to node 1 of the plan.

        The env holds wheel speeds over the period, i.e. a constant body twist, which moves the
        robot along a circular arc: inverting that arc (the SE(2) logarithm, the exact inverse
        of :func:`formation_env.core.kinematics.advance_pose`) lands the robot on the plan.
        """
        p0, p1 = self._pose(plan.z[:, 0], r.q), self._pose(plan.z[:, 1], r.q)
        dth = wrap_angle(p1[2] - p0[2])
        half = 0.5 * dth
        shrink = np.sin(half) / half if abs(half) > 1e-9 else 1.0
        c, s = np.cos(p0[2] + half), np.sin(p0[2] + half)
        dx, dy = (p1[:2] - p0[:2]) / (shrink * self.dt)
        twist = np.array([c * dx + s * dy, -s * dx + c * dy, dth / self.dt])
        wheels = self.geometry.wheels_from_twist(twist)
        if np.max(np.abs(wheels)) > self.config.wheel_speed_limit:
            r.saturations += 1
            wheels = self.geometry.saturate(wheels)
        s_dot = (plan.z[5, 1] - plan.z[5, 0]) / self.dt
        a_s = 2.0 * s_dot / self.config.virtual_speed_limit - 1.0
        return np.clip(np.concatenate([wheels / self.config.wheel_speed_limit, [a_s]]), -1.0, 1.0).astype(np.float32)

    # ------------------------------------------------------------------ statistics
    @property
    def stats(self) -> dict[str, dict[str, Any]]:
        """Per robot: solve time [ms] (median, p95, max), iterations, failures, rescues, solves, saturations."""
        out = {}
        for r in self.robots:
            t = np.asarray(r.solve_ms) if r.solve_ms else np.zeros(1)
            it = np.asarray(r.iterations) if r.iterations else np.zeros(1)
            out[self.agents[r.index]] = {
                "solves": len(r.solve_ms),
                "solve_ms": {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)), "max": float(t.max())},
                "iterations": {"median": float(np.median(it)), "max": int(it.max())},
                "failures": r.failures,
                "rescues": r.rescues,
                "wheel_saturations": r.saturations,
            }
        return out
