"""The distributed NMPC of Algorithm 1 as a policy over the env's own observation and action dicts.

Each robot ``i`` keeps its own controller state (last plan, warm start, statistics) and solves
its own problem (11) from ``observations["robot_i"]`` and the assumed trajectories its graph
neighbours sent over the :class:`~controllers.nmpc.network.Network`. Static knowledge (the path
map, its offset ``q_i``, the spacings ``p_ij`` of its edges, limits) comes from the env's config,
as it would be configured on a real robot; the env's internal state is never read.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from controllers.base import env_config
from controllers.nmpc.actions import PlanActions
from controllers.nmpc.checks import check_policy_options
from controllers.nmpc.comm_faults import UpdateSchedule
from controllers.nmpc.kernels import compile_kernels, kappa_lin, measure, pack_parameters, shift_plan
from controllers.nmpc.lemma import UpdateRecord
from controllers.nmpc.model import ETA, NU, NX, PHI_E, THETA_E, X_E, Y_E, S
from controllers.nmpc.network import Message, Network, align
from controllers.nmpc.options import SqpOptions, Weights
from controllers.nmpc.problem import LocalProblem, Solution
from controllers.nmpc.stability import check_stability_conditions
from controllers.nmpc.statistics import PolicyStatistics
from controllers.nmpc.terminal import terminal_ingredient
from controllers.nmpc.workers import SolverPool
from formation_env.core.model import validators
from formation_env.core.model.injected_faults import REST_ACTION
from formation_env.core.model.kinematics import WheelGeometry, wrap_angle
from formation_env.core.model.layout import ERROR_STATE, PROGRESS

# [m, rad] a robot measured this close to its last plan's node 1 (pose and s) went where the plan sent it
# (the actions are float32: the env lands a robot on the plan's pose to ~1e-7)
ARRIVED = 1e-5
MOTIONS = ("commanded", "measured")  # DistributedNMPC(motion=...)
FLOAT32_EPS = float(np.finfo(np.float32).eps)


@dataclass
class RobotState:
    """What robot ``i`` remembers between updates."""

    index: int
    neighbours: list[int]
    spacing: list[float]  # p_ij towards each neighbour
    q: float
    problem: LocalProblem
    p_ij: np.ndarray = field(default_factory=lambda: np.zeros(1))  # spacing, one per slot of its problem
    plan: Solution | None = None
    plan_step: int = -1  # control step at which ``plan`` starts
    own: Message | None = None  # the assumed trajectory it last sent
    tail: tuple[np.ndarray, np.ndarray] | None = None  # terminal-controller step beyond ``plan``
    solve_ms: list[float] = field(default_factory=list)
    costs: list[float] = field(default_factory=list)  # J_i* of each update (nan where the solve failed)
    stage_costs: list[float] = field(default_factory=list)  # its first interval, dt L_i
    history: list[UpdateRecord] = field(default_factory=list)  # each update's measurement, parameters, plan (Lemma 1)
    iterations: list[int] = field(default_factory=list)
    failures: int = 0
    rescues: int = 0  # fast-solver failures that IPOPT recovered
    saturations: int = 0
    # faults, each falling back to the shifted plan (or the terminal controller, or rest)
    nonfinite_observations: int = 0  # NaN or inf in its observation (or one of the wrong shape)
    solver_exceptions: int = 0  # a solve raised (any exception)
    worker_failures: int = 0  # its worker was dead, restarting or missed the deadline
    exceptions: int = 0  # anything else raised while computing its action
    nonfinite_actions: int = 0  # a non-finite action was replaced
    idle: int = 0  # periods between its own updates (UpdateSchedule.update_every)
    skipped: int = 0  # due updates skipped (UpdateSchedule.skip)
    last_z: np.ndarray | None = None  # the previous measurement (for the jitter model)


class DistributedNMPC(PolicyStatistics, PlanActions):
    """Distributed NMPC (Kanjanawanishkul and Zell, Sec. III, Algorithm 1).

    Args:
        env: the formation env (parallel env, Gymnasium view or wrapper) it will drive.
        horizon: intervals H of the prediction horizon; Tp = Tc = H dt (the paper: 3).
        solver: ``"gauss-newton"`` (Gauss-Newton SQP, IPOPT as its fallback), ``"ipopt"`` (IPOPT
            alone), or ``"auto"`` (the default, the same as ``"gauss-newton"``: with the QP solver
            chosen by horizon, see :class:`~controllers.nmpc.options.SqpOptions`, its mean and median
            updates are 3-20x faster than IPOPT's at horizons 3 to 20, start-up hand-offs to IPOPT
            included; ``benchmarks/bench_nmpc.py`` measures both).
        weights: :class:`~controllers.nmpc.options.Weights`: ``Q``, ``R``, ``W`` from the env's config unless
            given, ``P``, ``K``, ``kappa`` the paper's Sec. IV values by default.
        network: the communication :class:`Network` (default: perfect, immediate delivery).
        max_iter: solver iteration cap per update.
        rk4_steps: RK4 sub-steps per interval of the prediction model.
        workers: solve the robots' problems in this many processes, in parallel as on separate
            robots (0: one after another in this process). Call :meth:`close` when done.
        sqp: options of the Gauss-Newton SQP and its QP solver.
        schedule: asynchronous updates (own periods, skipped updates, clock jitter), see
            :class:`~controllers.nmpc.comm_faults.UpdateSchedule` (default: every robot every period).
        deadline: [s] the longest an update waits for the worker processes; a worker that misses
            it is killed and replaced, and its robots fall back for that update.
        motion: where an update takes the direction of motion ``phi_e`` and speed error ``eta`` from:
            ``"commanded"`` (the default: the last plan's, where the robot arrived where that plan sent
            it, see :meth:`_commanded`) or ``"measured"`` (the observation's, always; with
            ``Weights(terminal="paper")`` the controller of earlier versions).

    It never raises and never returns a non-finite action once running: a robot whose
    observation is not finite, whose solve raises or fails, or whose worker died or stalled
    applies its previous plan shifted by one period (its assumed trajectory), else the terminal
    controller, else rest (wheels and virtual vehicle stopped); each case is counted in
    :attr:`stats`. Communication faults are counted in ``network.counters``; :attr:`fault_stats`
    sums everything.

    Besides actions it records, per update, each robot's optimal cost ``J_i*`` of (11) and their
    sum ``J_Sigma*`` of eq. (16) (:attr:`j_sigma`), which Lemma 1 bounds (:meth:`lemma1`).
    """

    def __init__(
        self,
        env: Any,
        horizon: int = 3,
        solver: str = "auto",
        weights: Weights | None = None,
        network: Network | None = None,
        max_iter: int = 50,
        rk4_steps: int = 1,
        workers: int = 0,
        sqp: SqpOptions | None = None,
        schedule: UpdateSchedule | None = None,
        deadline: float = 1.0,
        motion: str = "commanded",
    ):
        cfg = env_config(env)
        # what a copy is rebuilt from (__reduce__): the solvers hold CasADi objects, which do not pickle
        self._init_args = dict(
            env=cfg,
            horizon=horizon,
            solver=solver,
            weights=weights,
            network=network,
            max_iter=max_iter,
            rk4_steps=rk4_steps,
            workers=workers,
            sqp=sqp,
            schedule=schedule,
            deadline=deadline,
            motion=motion,
        )
        horizon, max_iter, rk4_steps, workers = check_policy_options(
            cfg, horizon, solver, weights, network, max_iter, rk4_steps, workers
        )
        if sqp is not None and not isinstance(sqp, SqpOptions):
            raise ValueError(f"sqp: expected a controllers.nmpc.options.SqpOptions or None, got {type(sqp).__name__}")
        solver = "gauss-newton" if solver == "auto" else solver
        self.deadline = validators.real("deadline", deadline, 0.0, 3600.0, open="lo", unit="s")
        if motion not in MOTIONS:
            raise ValueError(f"motion: expected one of {', '.join(map(repr, MOTIONS))}, got {motion!r}")
        self.motion = motion
        if schedule is not None and not isinstance(schedule, UpdateSchedule):
            raise ValueError(
                f"schedule: expected a controllers.nmpc.comm_faults.UpdateSchedule or None, got {type(schedule).__name__}"
            )
        self.schedule = schedule or UpdateSchedule()
        if isinstance(self.schedule.update_every, tuple) and len(self.schedule.update_every) != cfg.n_robots:
            raise ValueError(
                f"schedule.update_every: expected one period per robot ({cfg.n_robots}), got "
                f"{len(self.schedule.update_every)}"
            )
        self.solver = solver
        self.config, self.path = cfg, cfg.resolved_path
        self.weights = (weights or Weights()).resolve(cfg)  # Q, R, W: the env's stage cost unless overridden
        self.horizon, self.dt = horizon, cfg.dt
        graph = cfg.graph
        self.network = network or Network(graph.neighbours)
        self.geometry = WheelGeometry(cfg.wheel_alpha, cfg.wheel_base, cfg.wheel_speed_limit)
        self._wheel_matrix = self.geometry.matrix  # eq. (6), a property that builds it on every read
        self._tables = tuple(self.path.tables)  # the path's arc-length tables, for the compiled kernels
        compile_kernels(self._tables)  # (or load them from numba's cache) before any loop is timed
        self.agents = [f"robot_{i}" for i in range(cfg.n_robots)]
        w_T = float(np.linalg.eigvalsh(graph.laplacian(self.weights.W))[-1]) if graph.edges else 0.0
        self.terminal = terminal_ingredient(self.weights, graph, cfg.dt, cfg.speed)
        p = {(i, j): pij for i, j, pij in graph.edges} | {(j, i): -pij for i, j, pij in graph.edges}
        self.robots = []
        specs = {}
        shared: dict[int, LocalProblem] = {}  # robots of equal degree solve the same parametric NLP
        for i, nbrs in enumerate(graph.neighbours):  # one solver per robot, built once
            specs[i] = dict(
                horizon=horizon,
                n_slots=max(len(nbrs), 1),
                dt=cfg.dt,
                weights=self.weights,
                wheel_matrix=self.geometry.matrix,
                wheel_limit=cfg.wheel_speed_limit,
                s_dot_max=cfg.virtual_speed_limit,
                w_T=w_T,
                terminal=self.terminal,
                solver=solver,
                max_iter=max_iter,
                rk4_steps=rk4_steps,
                sqp=sqp,
            )
            n_slots = specs[i]["n_slots"]
            if n_slots not in shared:  # it holds no robot's state: build once, share
                shared[n_slots] = LocalProblem(**specs[i])
            problem = shared[n_slots]
            spacing = [p[(i, j)] for j in nbrs]
            p_ij = np.zeros(problem.n_slots)
            p_ij[: len(spacing)] = spacing
            self.robots.append(RobotState(i, list(nbrs), spacing, cfg.offsets[i], problem, p_ij))
        self._pool = SolverPool(specs, workers) if workers != 0 else None
        self._step = 0
        self._episode = 0  # reset() starts the next (the Lemma 1 records pair updates within one)
        # Lemma 1: J_Sigma* rises by at most delta^2 xi per update, xi of eq. (17)
        self.xi = check_stability_conditions(self.weights, graph, cfg.dt, horizon).xi if graph.edges else 0.0
        self._act_s: list[float] = []  # wall time of each act() [s]
        self._loop_s: list[float] = []  # wall time from one act() start to the next: the closed loop's period
        self._last_act: float | None = None

    # ------------------------------------------------------------------ policy interface
    def reset(self, seed: int | None = None) -> None:
        """Forget plans and messages (statistics are kept; see :meth:`clear_stats`)."""
        self.network.reset(seed)
        self.schedule.reset(seed)
        for r in self.robots:
            r.plan, r.plan_step, r.own, r.tail, r.last_z = None, -1, None, None, None
        self._step = 0
        self._episode += 1
        self._last_act = None

    def clear_stats(self) -> None:
        for r in self.robots:
            r.solve_ms.clear()
            r.iterations.clear()
            r.costs.clear()
            r.stage_costs.clear()
            r.history.clear()
            r.failures = r.rescues = r.saturations = 0
            r.nonfinite_observations = r.solver_exceptions = r.worker_failures = r.exceptions = 0
            r.nonfinite_actions = r.idle = r.skipped = 0
        self._act_s.clear()
        self._loop_s.clear()
        self._last_act = None

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        start = time.perf_counter()
        if self._last_act is not None and self._step > 0:
            self._loop_s.append(start - self._last_act)
        self._last_act = start
        actions = self._act(observations)
        self._act_s.append(time.perf_counter() - start)
        return actions

    def _act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        k = self._step
        live = [(r, a) for r, a in zip(self.robots, self.agents) if a in observations]
        z0 = [self._observe(r, observations[a], k) for r, a in live]
        if k == 0:  # initialisation: assumed trajectories from the terminal controller, sent before solving
            for (r, _), z in zip(live, z0):
                if z is not None:
                    guess_z, _ = self._terminal_rollout(z, r.q)
                    r.own = Message(r.index, 0, guess_z[S].copy())
                    self.network.send(r.own, now=0)
        self.network.deliver(now=k)
        requests = {}
        for (r, _), z in zip(live, z0):
            mode = self.schedule.updates(r.index, k)  # asynchronous updates: who solves this period
            if mode != "update":
                r.idle += mode == "idle"
                r.skipped += mode == "skip"
            elif z is not None and r.last_z is not None:
                try:  # 2a: measure, prepare
                    requests[r.index] = self._request(r, z, k)
                except Exception:
                    r.exceptions += 1
        solutions = self._solve({i: req[0] for i, req in requests.items()})  # 2b: solve (11)
        self._record_costs([self.robots[i] for i in requests], solutions)
        actions, outgoing = {}, []
        for (r, agent), z in zip(live, z0):
            try:
                if z is None:  # nothing known: no measurement and no plan
                    actions[agent] = REST_ACTION.astype(np.float32)
                    continue
                request = requests.get(r.index)
                if request is not None:
                    plan = self._accept(r, z, k, solutions.get(r.index), *request[1])
                    self._record_update(r, k, request[0], plan)
                else:  # not updating (idle, skipped, blind or failed to prepare): the shifted plan
                    guess_z, guess_u = self._warm_start(r, z, k)
                    plan = Solution(guess_z, guess_u, False, 0, 0.0, "not updated")
                    r.plan, r.plan_step = plan, k
                actions[agent] = self._safe_action(r, plan, z)
                # Algorithm 1, 1b: the remaining plan, extended by the terminal controller (kept: it is
                # also the tail of the next warm start)
                r.tail = plan.tail if plan.tail is not None else self._terminal_rollout(plan.z[:, -1], r.q, steps=1)
                if request is not None:  # only an update sends; between updates neighbours extrapolate
                    r.own = Message(r.index, k + 1, np.concatenate([plan.z[S, 1:], r.tail[0][S, 1:]]))
                    outgoing.append(r.own)
            except Exception:  # never raise inside an episode
                r.exceptions += 1
                r.plan, r.plan_step, r.tail = None, -1, None
                actions[agent] = REST_ACTION.astype(np.float32)
        for msg in outgoing:  # 1c: transmit after every robot has solved (all use the same round)
            self.network.send(msg, now=k)
        self._step += 1
        return actions

    def _observe(self, r: RobotState, obs: Any, k: int) -> np.ndarray | None:
        """Robot ``r``'s state now: its measurement (aged by the schedule's jitter), or, if that is not
        finite, the node of its shifted last plan (counted), or ``None`` if it has no plan either."""
        z, finite = self._measure(obs)
        age = self.schedule.age()  # drawn every period, so a fault does not shift the sequence
        if not finite:
            r.nonfinite_observations += 1
            r.last_z = None  # the next finite measurement starts afresh (no interpolation, no solve now)
            if r.plan is None or not 0 < k - r.plan_step <= self.horizon:
                return None
            return r.plan.z[:, k - r.plan_step].copy()
        last, r.last_z = r.last_z, z  # measurements are never written in place
        if age and last is not None:  # measured `age` periods before t_k: between the last two observations
            dz = z - last
            dz[PHI_E : THETA_E + 1] = wrap_angle(dz[PHI_E : THETA_E + 1])
            if self.path.closed:
                dz[S] = self.path.wrap_difference(np.asarray(dz[S]))
            z = z - age * dz
            if self.schedule.compensate and r.plan is not None and k - r.plan_step == 1:
                # the measurement is time-stamped and the robot knows what it applied: predict it
                # forward by its age along the last plan's first interval (latency compensation)
                step = r.plan.z[:, 1] - r.plan.z[:, 0]
                step[PHI_E : THETA_E + 1] = wrap_angle(step[PHI_E : THETA_E + 1])
                z = z + age * step
        return self._commanded(r, z, k) if self.motion == "commanded" else z

    def _commanded(self, r: RobotState, z: np.ndarray, k: int) -> np.ndarray:
        """``z`` with the direction of motion and speed error the last plan commanded, where the robot
        arrived where that plan sent it.

        ``phi_e`` and ``eta`` of (9) are the robot's commanded motion, which ``u_2`` and ``u_4`` steer
        continuously; the env carries the robot onto the plan's next pose with wheel speeds held over
        the period, whose direction and speed differ from the plan's there (by up to ~1e-3 rad and
        m/s at the paper's weights, more while starting). Where the pose and ``s`` measured agree with
        the plan's node 1 (within :data:`ARRIVED`), the update continues from the commanded motion, so
        that the plan's next node is the state the next update starts from (Lemma 1's candidate);
        otherwise (a first update, a shove, a saturated or delayed action, a fault) from the
        measurement.
        """
        plan = r.plan
        if plan is None or k - r.plan_step != 1:
            return z
        node = plan.z[:, 1]
        gap = np.abs(z[[X_E, Y_E]] - node[[X_E, Y_E]]).max()
        gap = max(gap, abs(wrap_angle(z[THETA_E] - node[THETA_E])))
        ds = z[S] - node[S]
        ds = abs(self.path.wrap_difference(np.asarray(ds)) if self.path.closed else ds)
        # s is read from the observation's float32 progress times the path's length: on a long path its
        # resolution is coarser than ARRIVED
        if not (gap <= ARRIVED and ds <= max(ARRIVED, 4 * FLOAT32_EPS * self.path.length)):
            return z
        out = z.copy()
        out[PHI_E], out[ETA] = node[PHI_E], node[ETA]
        return out

    # ------------------------------------------------------------------ one robot's update
    def _measure(self, obs: Any) -> tuple[np.ndarray, bool]:
        """State ``(x_e, y_e, phi_e, theta_e, eta, s)`` from the robot's own observation, and whether it
        is finite (an observation of the wrong shape or type is as good as none: NaN)."""
        try:
            z = np.empty(NX)
            if isinstance(obs, np.ndarray) and obs.dtype == np.float32 and obs.ndim == 1:  # the env's own
                return z, measure(obs, PROGRESS, self.path.length, z)
            o = np.asarray(obs, dtype=np.float64)
            z = np.concatenate([o[ERROR_STATE], [o[PROGRESS] * self.path.length]])
            return z, z.shape == (NX,) and bool(np.all(np.isfinite(z)))
        except Exception:
            return np.full(NX, np.nan), False

    def _request(self, r: RobotState, z0: np.ndarray, k: int) -> tuple[tuple, tuple[np.ndarray, np.ndarray]]:
        """Arguments of robot ``r``'s solve (from its measurement and messages), and its warm start."""
        H, prob, step = self.horizon, r.problem, self.config.speed * self.dt
        guess_z, guess_u = self._warm_start(r, z0, k)
        # neighbours' assumed trajectories on this step's grid, one row per slot (unwrapped next to
        # s_i when packed; the slots without one are zeros there); stale messages extended at the
        # reference speed u_o: the virtual vehicles' s_dot ~ u_o
        mask, s_nb = np.zeros(prob.n_slots), np.empty((prob.n_slots, H + 1))
        received = self.network.received(r.index, k, H, step)
        for slot, j in enumerate(r.neighbours):
            s_j = received.get(j)
            if s_j is not None:
                mask[slot], s_nb[slot] = 1.0, s_j
        own = r.own is not None
        s_own = align(r.own, k, H, step) if own else guess_z[S]
        params = np.empty(prob.n_p)
        pack_parameters(
            r.q, self.config.speed, guess_z[S], s_own, own, mask, r.p_ij, s_nb, z0[S], params, *self._tables
        )
        compat = self.dt**2 * self.weights.kappa if k > 0 else np.inf  # from the second update on
        # multipliers only from the same solver's converged plan: IPOPT's (after a hand-off) sit on
        # another path and stall the SQP at its first step
        lam = r.plan.lam if r.plan is not None and r.plan.success and not r.plan.rescued else ()
        return (z0, params, guess_z, guess_u, compat, lam), (guess_z, guess_u)

    def _record_costs(self, live: list[RobotState], solutions: dict[int, Solution | None]) -> None:
        """Each robot's optimal cost ``J_i*`` and its first interval (nan where its solve failed)."""
        for r in live:
            sol = solutions[r.index]
            ok = sol is not None and sol.success
            r.costs.append(sol.cost if ok else np.nan)
            r.stage_costs.append(sol.stage_cost if ok else np.nan)

    def _record_update(self, r: RobotState, k: int, args: tuple, plan: Solution) -> None:
        """Keep what the measured Lemma 1 check needs of this update (references to its own arrays)."""
        tail = plan.tail if plan.tail is not None else (np.full((NX, 2), np.nan), np.full((NU, 1), np.nan))
        ok = plan.success and np.isfinite(plan.cost)
        r.history.append(
            UpdateRecord(
                self._episode,
                k,
                args[0],
                args[1],
                plan.z,
                plan.u,
                tail,
                plan.cost,
                plan.stage_cost,
                ok,
                args[4],
                r.last_z if r.last_z is not None else args[0],
            )
        )

    def _solve(self, requests: dict[int, tuple]) -> dict[int, Solution | None]:
        """Every robot's solve, in worker processes if configured; ``None`` marks a solver exception
        or a worker that was dead, restarting or late (counted per robot)."""
        if not requests:
            return {}
        out: dict[int, Solution | None] = {}
        if self._pool is not None:
            try:
                out, lost = self._pool.solve(requests, self.deadline)
            except Exception:  # the pool itself broke: every robot falls back this update
                out, lost = {}, set(requests)
            for i in requests:
                if i in lost:
                    self.robots[i].worker_failures += 1
                elif out.get(i) is None:
                    self.robots[i].solver_exceptions += 1
            return out
        for i, args in requests.items():
            try:
                out[i] = self.robots[i].problem.solve(*args)
            except Exception:  # CasADi or any other error: never raise inside an episode
                self.robots[i].solver_exceptions += 1
                out[i] = None
        return out

    def _accept(
        self, r: RobotState, z0: np.ndarray, k: int, sol: Solution | None, guess_z: np.ndarray, guess_u: np.ndarray
    ) -> Solution:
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

    def __reduce__(self) -> tuple:
        """A copy (pickle, deepcopy, a Ray task's argument) is the controller as constructed, its solvers and
        worker processes built anew where it is loaded; ``reset()`` it, as any controller, before an episode."""
        return (_rebuild, (self._init_args,))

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
            # the whole plan moved next to the measurement: on a closed path this is a whole lap
            # where the measured s has wrapped (to ~0) but the plan's nodes run on past L
            z, u = np.empty((NX, H + 1)), np.empty((NU, H))
            shift_plan(r.plan.z, r.plan.u, tail_z, tail_u, z0, z, u)
            return z, u
        return self._terminal_rollout(z0, r.q)

    def _terminal_rollout(self, z0: np.ndarray, q: float, steps: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """States and inputs of the terminal controller from ``z0`` over ``steps`` intervals.

        Outside a solve the neighbours' plans are not at hand: the virtual vehicle runs at ``u_o``
        (no formation term), as at the first update, when none has been received."""
        steps = self.horizon if steps is None else steps
        z, u = np.zeros((NX, steps + 1)), np.zeros((NU, steps))
        z[:, 0] = z0
        F = self.robots[0].problem.rollout_step  # the prediction model's RK4 step, on its own arrays
        z_k, u_k, kappa_k, q_k, u_o = F.inputs
        q_k[0], u_o[0] = q, self.config.speed
        for k in range(steps):
            kappa_k[:] = self._kappa_lin(z[S : S + 1, k])[:, 0]
            u[:, k] = self.terminal.control(z[:, k], 0.0, kappa_k, q, self.config.speed, self.dt)
            z_k[:], u_k[:] = z[:, k], u[:, k]
            z[:, k + 1] = F()[0]
        return z, u

    def _kappa_lin(self, s: np.ndarray) -> np.ndarray:
        """``(k_bar, dk/ds, s_bar)`` at arc lengths ``s``, shaped ``(3, len(s))``."""
        s = np.ascontiguousarray(s, dtype=np.float64)
        out = np.empty((3, len(s)))
        kappa_lin(s, out, *self._tables)
        return out


def _rebuild(init_args: dict[str, Any]) -> DistributedNMPC:
    return DistributedNMPC(**init_args)
