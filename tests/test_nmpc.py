"""The distributed NMPC: model agreement with the env, closed loops that must succeed, error paths."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from controllers import DistributedNMPC, Weights, check_stability_conditions
from controllers.nmpc.lemma import TOLERANCE
from controllers.nmpc.model import Discretisation, rates
from controllers.nmpc.network import Message, Network, align
from formation_env import FormationParallelEnv, parallel_env
from formation_env.core.model.kinematics import error_dynamics
from formation_env.core.model.layout import PROGRESS, THETA_E, X_E, Y_E
from formation_env.rollout import run_episode


def casadi_rates():
    z, u, kl, q, u_o = ca.SX.sym("z", 6), ca.SX.sym("u", 4), ca.SX.sym("kl", 3), ca.SX.sym("q"), ca.SX.sym("u_o")
    return ca.Function("f", [z, u, kl, q, u_o], [rates(z, u, kl, q, u_o)])


def test_casadi_model_equals_the_numpy_model_on_random_states():
    f = casadi_rates()
    rng = np.random.default_rng(0)
    for _ in range(50):
        z, u = rng.normal(size=6) * [0.3, 0.3, 1, 1, 0.3, 3], rng.normal(size=4)
        kappa, q = rng.uniform(-1, 1.5), rng.uniform(-0.4, 0.4)
        expected, s_dot = error_dynamics(tuple(z[:5]), tuple(u), kappa, q, 0.4)
        got = np.asarray(f(z, u, [kappa, 0.3, z[5]], q, 0.4)).ravel()
        np.testing.assert_allclose(got, [*expected, s_dot], rtol=1e-12, atol=1e-12)


def test_applied_action_lands_the_robot_on_its_plan():
    """The wheel speeds sent to the env carry each robot exactly onto node 1 of its plan."""
    env = parallel_env()
    policy = DistributedNMPC(env)
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    for _ in range(5):
        actions = policy.act(obs)
        obs, *_ = env.step(actions)
        for r in policy.robots:
            o = obs[f"robot_{r.index}"]
            z1 = r.plan.z[:, 1]
            np.testing.assert_allclose(o[[X_E, Y_E, THETA_E]], z1[[0, 1, 3]], atol=1e-5)
            assert env.config.resolved_path.wrap_difference(
                o[PROGRESS] * env.config.resolved_path.length - z1[5]
            ) == pytest.approx(0, abs=1e-5)


def test_rk4_discretisation_converges_to_the_continuous_model():
    f = casadi_rates()
    z, u = np.array([0.1, -0.1, 0.2, 0.1, -0.05, 1.0]), np.array([0.05, -0.1, 0.2, 0.01])
    kl = [0.8, 0.1, 1.0]
    coarse = np.asarray(Discretisation(0.12, 1).function()(z, u, kl, 0.4, 0.4)).ravel()
    fine = np.asarray(Discretisation(0.12, 50).function()(z, u, kl, 0.4, 0.4)).ravel()
    np.testing.assert_allclose(coarse, fine, atol=1e-6)
    euler = z + 1e-4 * np.asarray(f(z, u, kl, 0.4, 0.4)).ravel()
    np.testing.assert_allclose(
        np.asarray(Discretisation(1e-4, 1).function()(z, u, kl, 0.4, 0.4)).ravel(), euler, atol=1e-8
    )


def closed_loop(scenario, seed=0, **kwargs):
    env = parallel_env(scenario=scenario)
    policy = DistributedNMPC(env, **kwargs)
    ep = run_episode(env, policy, seed=seed)
    k = int(round(10.0 / env.config.dt))
    return env, policy, ep, k


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["gauss-newton", "ipopt"])
def test_paper_experiment_keeps_the_flexible_formation(solver):
    env, policy, ep, k = closed_loop("paper-triangle", solver=solver)
    assert not ep.terminated and len(ep.reward) == env.config.max_steps
    assert ep.metrics["formation_error"][k:].max() < 0.05
    assert ep.metrics["cross_track_error"][k:].max() < 0.05
    speed = ep.metrics["speed"][k:].mean(axis=0)
    assert speed[1] < min(speed[0], speed[2])  # R2, on the inner side of the turn, is the slowest
    stats = policy.stats
    assert set(stats) == set(env.possible_agents)
    assert all(s["solves"] == env.config.max_steps for s in stats.values())
    assert sum(s["failures"] for s in stats.values()) <= 3
    assert {"mean", "median", "p95", "p99", "max"} <= set(stats["robot_0"]["solve_ms"])
    assert {"failures", "rescues", "iterations", "wheel_saturations"} <= set(stats["robot_0"])


@pytest.mark.slow
def test_many_laps_of_a_closed_path_need_no_rescue_after_the_first_update():
    """12 laps: each time a virtual vehicle wraps from s ~ L to s ~ 0 the warm start must follow it."""
    env = parallel_env(max_steps=2000)
    policy = DistributedNMPC(env)
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    late = []  # (step, robot) of every hand-off to IPOPT or failure after the first update
    laps = np.zeros(env.config.n_robots)
    k = 0
    while env.agents:
        before = [(r.rescues, r.failures) for r in policy.robots]
        actions = policy.act(obs)
        late += [(k, r.index) for r, b in zip(policy.robots, before) if k > 0 and (r.rescues, r.failures) != b]
        s_before = np.array([obs[a][PROGRESS] for a in env.possible_agents])
        obs, *_ = env.step(actions)
        laps += np.array([obs[a][PROGRESS] for a in env.possible_agents]) < s_before - 0.5  # progress wrapped
        k += 1
    assert k == 2000 and laps.min() >= 10, laps
    assert late == []
    assert sum(s["failures"] for s in policy.stats.values()) == 0


@pytest.mark.parametrize("horizon", [40, 100])
def test_horizons_past_half_a_lap_solve_on_a_small_circle(horizon):
    """On a circle of 3.8 m a horizon of 40 steps reaches past half a lap, one of 100 past a whole lap:
    the trajectories exchanged must stay continuous along the horizon, or the compatibility
    constraint of (11) cannot hold and every solve fails."""
    from formation_env.core.model.reference_paths import Circle

    env = parallel_env(path=Circle(0.6), offsets=(-0.1, 0.1, -0.1), max_steps=40)
    policy = DistributedNMPC(env, horizon=horizon)
    assert horizon * env.config.speed * env.config.dt > 0.5 * env.sim.path.length
    run_episode(env, policy, seed=0)
    assert [r.failures for r in policy.robots] == [0, 0, 0]
    assert max(r.rescues for r in policy.robots) <= 2  # the first update may hand off to IPOPT


@pytest.mark.slow
@pytest.mark.parametrize("scenario", ["circle-square", "ellipse-chain-6"])
def test_other_scenarios_keep_the_formation(scenario):
    env, policy, ep, k = closed_loop(scenario, seed=1)
    assert not ep.terminated
    assert ep.metrics["formation_error"][k:].max() < 0.05, scenario
    assert ep.metrics["cross_track_error"][k:].max() < 0.05, scenario
    q = np.asarray(env.config.offsets)
    speed = ep.metrics["speed"][k:].mean(axis=0)
    assert speed[q == q.max()].max() < speed[q < q.max()].min()  # inner robots slower than outer ones


def test_policy_reads_observations_not_env_state():
    """Built from one env, it drives another with the same configuration: only observations flow."""
    policy = DistributedNMPC(parallel_env(scenario="line-triangle"))
    env = parallel_env(scenario="line-triangle", max_steps=60)
    ep = run_episode(env, policy, seed=2)
    assert ep.metrics["cross_track_error"][-10:].max() < 0.05


def test_solver_failures_fall_back_and_never_raise(monkeypatch):
    env = parallel_env(max_steps=20)
    policy = DistributedNMPC(env)

    def broken(*args, **kwargs):
        raise RuntimeError("solver exploded")

    for r in policy.robots:
        monkeypatch.setattr(r.problem, "fast", broken)  # the SQP raises: IPOPT rescues every update
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
    assert all(s["failures"] == 0 and s["rescues"] == 20 for s in policy.stats.values())
    for r in policy.robots:  # every solver raises: the shifted plan (or terminal controller) drives
        monkeypatch.setattr(r.problem, "rescue", broken)
        monkeypatch.setattr(r.problem, "solver", broken)
    policy.clear_stats()
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    while env.agents:
        actions = policy.act(obs)
        assert all(np.all(np.isfinite(a)) and a.shape == (4,) for a in actions.values())
        obs, *_ = env.step(actions)
    assert all(s["failures"] == 20 for s in policy.stats.values())


def test_bad_options_are_refused():
    env = parallel_env()
    with pytest.raises(ValueError, match="solver"):
        DistributedNMPC(env, solver="snopt")
    with pytest.raises(ValueError, match="horizon"):
        DistributedNMPC(env, horizon=0)
    with pytest.raises(ValueError, match="motion: expected one of 'commanded', 'measured', got 'planned'"):
        DistributedNMPC(env, motion="planned")
    with pytest.raises(ValueError, match="loss"):
        Network([[1], [0]], loss=1.5)


def test_network_delay_loss_and_alignment():
    net = Network([[1], [0]], delay=1, loss=0.0, seed=0)
    net.send(Message(0, 5, np.array([1.0, 1.1, 1.2, 1.3])), now=5)
    net.deliver(now=5)
    assert net.inbox(1) == {}
    net.deliver(now=6)
    msg = net.inbox(1)[0]
    # beyond its end a message is extended at the reference speed (step per period), not its last rate
    np.testing.assert_allclose(align(msg, now=6, horizon=3, step=0.05), [1.1, 1.2, 1.3, 1.35])
    # a message staler than its length: the gap is extrapolated too, not held at its last sample
    np.testing.assert_allclose(align(msg, now=10, horizon=3, step=0.05), [1.4, 1.45, 1.5, 1.55])
    lossy = Network([[1], [0]], loss=0.5, seed=3)
    for k in range(200):
        lossy.send(Message(0, k, np.zeros(2)), now=k)
    again = Network([[1], [0]], loss=0.5, seed=3)
    for k in range(200):
        again.send(Message(0, k, np.zeros(2)), now=k)
    assert 60 < lossy.dropped < 140 and lossy.dropped == again.dropped


def test_stability_conditions_of_the_paper():
    report = check_stability_conditions()
    holds = report.holds
    assert all(v for k, v in holds.items() if k.startswith("(14)"))
    assert holds["Assumption 4: lambda_min(Q_S) <= lambda_2(W_S)"]
    assert holds["Assumption 4: lambda_max(Q_S) <= lambda_max(W_S)"]
    assert report.lambda_2_W == pytest.approx(0.05) and report.lambda_max_W == pytest.approx(0.15)
    assert report.w_T == report.lambda_max_W
    assert report.xi == pytest.approx(0.05 * 10 * 4 * 1.0 * 2 * 2 * 0.36)
    assert 0 < report.delta_max < 0.12 and not holds["update period: delta <= delta_max (eq. (20))"]
    assert "delta_max" in str(report)
    with pytest.raises(ValueError, match="r: expected"):
        check_stability_conditions(r=2.0, rho_max=1.0)


@pytest.mark.slow
def test_worker_processes_give_the_same_closed_loop():
    def run(workers):
        env = parallel_env(max_steps=15)
        policy = DistributedNMPC(env, workers=workers)
        try:
            return run_episode(env, policy, seed=4).pose
        finally:
            policy.close()

    assert np.array_equal(run(0), run(2))
    with pytest.raises(ValueError, match="workers"):
        DistributedNMPC(parallel_env(), workers=-1)


def _paper_loop(steps, shove=None, at=None):
    """The paper's experiment for ``steps`` periods; ``shove`` [m] moves robot 2 (index 1) sideways
    (along its heading's normal) just before the env step ``at``."""
    env = parallel_env(max_steps=steps)
    policy = DistributedNMPC(env)
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    for t in range(steps):
        if t == at:
            theta = env.sim.pose[0, 1, 2]
            env.sim.pose[0, 1, :2] += shove * np.array([-np.sin(theta), np.cos(theta)])
        obs, *_ = env.step(policy.act(obs))
    return env, policy


def test_j_sigma_is_recorded_finite_and_the_lemma_1_check_splits_each_rise_into_the_proofs_terms():
    env, policy = _paper_loop(60)
    j = policy.j_sigma
    assert j.shape == (60,) and np.all(np.isfinite(j)) and np.all(j >= 0)
    # J_Sigma* is the sum of the robots' J_i*, the unscaled cost of (11)
    np.testing.assert_allclose(j, np.sum([r.costs for r in policy.robots], axis=0))
    assert j[-1] < j[0]  # the formation is reached: the optimal cost falls
    lemma = policy.lemma1()
    assert len(lemma.rise) == lemma.summary()["updates_checked"] == 58  # pairs (t_k, t_k+1) from k = 1 on
    np.testing.assert_array_equal(lemma.steps, np.arange(1, 59))
    np.testing.assert_allclose(lemma.j_sigma, j[1:59])
    np.testing.assert_allclose(lemma.rise, np.diff(j[1:]), rtol=1e-12, atol=1e-18)
    # the telescoped chain is exact: rise = suboptimality + mismatch - stage + coupling + terminal
    chain = lemma.suboptimality + lemma.mismatch - lemma.stage + lemma.coupling + lemma.terminal + lemma.residual
    np.testing.assert_allclose(chain, lemma.rise, rtol=0, atol=1e-16)
    assert np.abs(lemma.residual).max() < 1e-16
    # signs known on the nominal loop: a stage cost is positive; re-optimising from the measured state
    # beats the feasible shifted candidate (the solver is optimal, up to rounding at costs of ~1e-11);
    # the candidate satisfies (11)'s constraints
    assert np.all(lemma.stage > 0) and np.all(lemma.suboptimality <= TOLERANCE) and lemma.candidate_feasible.all()
    # the applied action lands on the plan's pose (float32 actions), not on its phi_e and eta (the env's
    # held wheel speeds); the update continues from the commanded ones, so the candidate is the plan's
    assert lemma.pose_error.max() < 1e-6 and lemma.phi_error.max() > 1e-3 and lemma.eta_error.max() > 1e-3
    assert np.abs(lemma.mismatch).max() < 1e-7
    s = lemma.summary()
    assert s["bound"] == pytest.approx(env.config.dt**2 * policy.xi)
    # xi from the recorded trajectories, its bound holding on the realised coupling change
    assert 0 < s["rho_measured"] < 1 and s["xi_measured"] < policy.xi
    assert s["kappa_realised"] <= policy.weights.kappa and s["coupling_max"] <= s["bound_measured"]


def test_the_lemma_1_terms_have_the_proofs_signs_where_they_are_known():
    """On one recorded update pair, messages rewritten so that each term's value is known."""
    from controllers.nmpc.lemma import _unpack, robot_terms

    _, policy = _paper_loop(6)
    r = policy.robots[0]  # R1: one neighbour, R2
    a, b = r.history[3], r.history[4]
    layout, H = r.problem.layout, r.problem.horizon
    base = robot_terms(policy, r, a, b)
    assert base["stage"] > 0 and base["suboptimality"] < 0 and abs(base["residual"]) < 1e-17

    def with_neighbour(s_new):  # b's parameters with R2's trajectory replaced (J*(t_k+1) as recorded)
        params = b.params.copy()
        start = layout.size - (H + 1) * layout.n_slots
        params[start : start + H + 1] = s_new
        return dataclasses.replace(b, params=params)

    P0 = _unpack(layout, a.params)
    p, W, dt = P0["p_ij"][0, 0], policy.weights.W, policy.dt
    old = dt * W * np.sum((a.z[5, 2:] - P0["s_nb"][2:, 0] + p) ** 2)
    # R2 sends at t_k+1 exactly what R1 had assumed at t_k: no coupling change
    same = robot_terms(policy, r, a, with_neighbour(np.r_[P0["s_nb"][1:, 0], P0["s_nb"][-1, 0]]))
    assert same["coupling"] == pytest.approx(0.0, abs=1e-18)
    # R2 sends the formation with R1's plan: the change is minus the old coupling cost
    formed = robot_terms(policy, r, a, with_neighbour(np.r_[a.z[5, 1:] + p, 0.0]))
    # ... and the terminal penalty's formation part at node H (its weight c/2) falls to 0 with it
    end = 0.5 * policy.terminal.formation_weight * (a.z[5, H] - P0["s_nb"][H, 0] + p) ** 2
    assert formed["coupling"] == pytest.approx(-old - end, rel=1e-9) and formed["coupling"] < 0
    # the robot measured exactly where its plan put it: no mismatch (up to the curvature's linearisation points)
    on_plan = robot_terms(policy, r, a, dataclasses.replace(b, z0=a.z[:, 1].copy(), measured=a.z[:, 1].copy()))
    assert abs(on_plan["mismatch"]) < 1e-3 * on_plan["stage"] and on_plan["pose_error"] == 0.0
    # ... and moved away from it: the candidate costs more from there
    shoved = a.z[:, 1].copy()
    shoved[1] += 0.1
    assert robot_terms(policy, r, a, dataclasses.replace(b, z0=shoved))["mismatch"] > 0


def test_a_robot_shoved_mid_run_is_reported_by_the_lemma_1_check():
    _, nominal = _paper_loop(30)
    _, policy = _paper_loop(30, shove=0.3, at=20)
    ref, lemma = nominal.lemma1(), policy.lemma1()
    np.testing.assert_allclose(lemma.slack[:18], ref.slack[:18], rtol=1e-9, atol=1e-18)  # the same loop until then
    k = int(np.flatnonzero(lemma.steps == 20)[0])  # the pair (t_20, t_21): the shove happened in between
    assert lemma.outside[k] and lemma.pose_error[k] == pytest.approx(0.3, rel=1e-2)  # y_e, in the path's frame
    # the nominal loop's same update is inside; the shoved one is outside through the mismatch between
    # the measured state and the plan, and it is the only update outside
    assert not ref.outside.any() and np.flatnonzero(lemma.outside).tolist() == [k]
    assert lemma.slack[k] < -1e-3 and lemma.mismatch[k] > 1e-3 > 1e5 * abs(ref.mismatch[k])
    # the former check, rise against delta^2 xi with the illustrative rho_max = 1, misses it
    assert lemma.rise[k] < lemma.bound


@pytest.mark.parametrize(
    "terminal, motion, outside",
    [("lqr", "commanded", "none"), ("paper", "commanded", "terminal"), ("lqr", "measured", "mismatch")],
)
def test_the_nominal_loop_keeps_the_proofs_inequality_with_the_lqr_terminal_ingredient(terminal, motion, outside):
    """docs/nmpc.md, "Lemma 1 and Theorem 1, measured": the default controller keeps the proof's
    inequality in every nominal update; the paper's terminal ingredient leaves it through the terminal
    term (it does not pay for the tail's formation error), and updates from the measured direction of
    motion and speed leave it through the mismatch (the env's held wheel speeds cannot follow the plan's
    continuous phi_e and eta)."""
    env = FormationParallelEnv(max_steps=250)  # formation-env experiment: seed 0, 30 s
    policy = DistributedNMPC(env, horizon=3, weights=Weights(terminal=terminal), motion=motion)
    run_episode(env, policy, seed=0)
    lemma = policy.lemma1()
    s = lemma.summary()
    assert s["updates_checked"] == 248 and s["candidate_infeasible"] == 0
    if outside == "none":  # every update is inside, the resolved ones included
        # the check tells a violation from rounding while J_Sigma* is above it: the first 8 s or so
        assert 60 <= s["resolved"] <= 100 and lemma.resolved[:60].all()
        assert s["outside"] == 0 and s["outside_resolved"] == 0
        assert s["terminal_positive"] == 0 and s["suboptimality_positive"] == 0
        assert s["mismatch_max"] < 1e-7
        # by a margin: every resolved update keeps more than 1% of J_Sigma* as slack (a median 10%)
        rel = lemma.slack[lemma.resolved] / lemma.j_sigma[lemma.resolved]
        assert rel.min() > 0.01 and np.median(rel) > 0.05
    elif outside == "terminal":
        assert s["outside_share"] > 0.9 and s["terminal_positive"] == s["updates_checked"]
        assert s["resolved"] == s["updates_checked"]  # J_Sigma* never settles to rounding
        # without the terminal term every update would be inside
        assert np.all(lemma.rise - lemma.terminal <= -lemma.stage + lemma.coupling + TOLERANCE)
    else:
        assert s["outside_share"] > 0.5 and s["terminal_positive"] == 0 and s["outside_resolved"] > 0.5 * s["resolved"]
        assert np.all((lemma.suboptimality + lemma.mismatch)[lemma.outside] > TOLERANCE)


def test_stats_report_the_tail_and_the_loop():
    env = parallel_env(max_steps=20)
    policy = DistributedNMPC(env, horizon=10)
    run_episode(env, policy, seed=0)
    s = policy.stats["robot_1"]
    t = s["solve_ms"]
    assert t["median"] <= t["p99"] <= t["max"] and t["mean"] > 0
    assert 0.0 <= s["converged"] <= 1.0
    loop = policy.loop_stats
    assert loop["periods"] == 19 and loop["real_time_factor"] > 0 and 0.0 < loop["outside_solvers"] < 1.0
    policy.clear_stats()
    assert policy.j_sigma.size == 0 and policy.loop_stats["periods"] == 0 and policy.lemma1().rise.size == 0


def test_sqp_options_pick_the_qp_solver_by_horizon_and_refuse_unknown_ones():
    from controllers.nmpc.problem import QRQP_MAX_HORIZON, ParameterLayout, SqpOptions

    assert SqpOptions().qp_solver(QRQP_MAX_HORIZON) == "qrqp"
    assert SqpOptions().qp_solver(QRQP_MAX_HORIZON + 1) == "hpipm"
    env = parallel_env()
    policy = DistributedNMPC(env, horizon=10)
    assert policy.robots[0].problem.sqp.qp_solver(10) == "hpipm"
    assert policy.robots[0].problem is policy.robots[2].problem  # equal degree: one shared solver
    with pytest.raises(ValueError, match="qpsol"):
        DistributedNMPC(env, sqp=SqpOptions(qpsol="gurobi"))
    layout = ParameterLayout(horizon=3, n_slots=2)
    with pytest.raises(ValueError, match="s_nb needs 4x2"):
        layout.pack(
            q=0,
            u_o=0.4,
            kappa_lin=np.zeros((3, 4)),
            s_own=np.zeros(4),
            mask=np.zeros(2),
            p_ij=np.zeros(2),
            s_nb=np.zeros(3),
        )


def test_the_stage_cost_weights_come_from_the_env_unless_overridden():
    env = parallel_env(state_weights=(0.1, 0.1, 1e-3, 1e-3, 0.1), formation_weight=0.2)
    w = DistributedNMPC(env).weights
    assert w.Q == env.config.state_weights and w.R == env.config.input_weights and w.W == 0.2
    assert DistributedNMPC(env, weights=Weights(W=0.05)).weights.W == 0.05
    paper = DistributedNMPC(parallel_env()).weights
    assert paper.Q == (0.05, 0.05, 1e-4, 1e-4, 0.05) and paper.R == (1e-5, 1e-5, 1e-5, 5e-6) and paper.W == 0.05


def test_the_cost_returned_with_a_solution_is_the_true_cost_at_it():
    env = parallel_env(max_steps=5)
    policy = DistributedNMPC(env)
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    captured = []
    for problem in {id(r.problem): r.problem for r in policy.robots}.values():  # robots of equal degree share one
        solve = problem.solve

        def spy(*args, _solve=solve, _problem=problem):
            sol = _solve(*args)
            captured.append((_problem, args[1], sol))
            return sol

        problem.solve = spy
    policy.act(obs)
    assert len(captured) == 3
    for problem, params, sol in captured:
        J, L0 = (float(v) for v in problem.cost_function(sol.w, params))
        assert (
            sol.success and sol.cost == pytest.approx(J, rel=1e-12) and sol.stage_cost == pytest.approx(L0, rel=1e-12)
        )
        assert 0 < sol.stage_cost < sol.cost


def test_sqp_options_are_checked():
    from controllers.nmpc.problem import SqpOptions

    for bad, match in (
        ({"max_iter": -1}, "max_iter"),
        ({"tol_pr": float("nan")}, "tol_pr"),
        ({"qpsol": "x"}, "qpsol"),
        ({"hpipm_mode": "fast"}, "hpipm_mode"),
        ({"hpipm_tol": 0.0}, "hpipm_tol"),
    ):
        with pytest.raises(ValueError, match=match):
            SqpOptions(**bad)
    with pytest.raises(ValueError, match="sqp"):
        DistributedNMPC(parallel_env(), sqp="x")
    assert SqpOptions(max_iter=40).max_iter == 40


def test_a_pickled_or_copied_controller_acts_as_the_original():
    """DistributedNMPC holds CasADi solvers, which do not pickle: a copy is rebuilt (e.g. for a Ray task)."""
    import copy
    import pickle

    env = parallel_env(max_steps=6)
    policy = DistributedNMPC(env, horizon=3)
    for twin in (pickle.loads(pickle.dumps(policy)), copy.deepcopy(policy)):
        runs = []
        for controller in (policy, twin):
            obs, _ = env.reset(seed=3)
            controller.reset(seed=3)
            actions = []
            while env.agents:
                act = controller.act(obs)
                actions.append(np.stack([act[a] for a in sorted(act)]))
                obs, *_ = env.step(act)
            runs.append(np.array(actions))
        np.testing.assert_array_equal(runs[0], runs[1])
