"""The terminal ingredient (controllers/nmpc/terminal.py): (13) for the designed one, its failure for the paper's."""

from dataclasses import replace

import numpy as np
import pytest

from controllers import Weights
from controllers.nmpc.model import Discretisation
from controllers.nmpc.terminal import design, linearised, paper, team_decrease, team_matrix, terminal_ingredient
from formation_env.core.model.config import FormationConfig
from formation_env.core.model.formation import FormationGraph

CONFIG = FormationConfig()
DT, U_O = CONFIG.dt, CONFIG.speed
WEIGHTS = Weights().resolve(CONFIG)
GRAPHS = {
    "chain-3": FormationGraph(3, ((0, 1, -0.4), (1, 2, -0.4))),
    "triangle": FormationGraph(3, ((0, 1, -0.4), (1, 2, -0.4), (0, 2, -0.8))),
    "star-5": FormationGraph(5, tuple((0, j, -0.3 * j) for j in range(1, 5))),
    "chain-8": FormationGraph(8, tuple((i, i + 1, -0.3) for i in range(7))),
}


def step_cost(ingredient, z, u, z_next):
    """``V(next) - V + dt L`` of one robot without neighbours (the stage cost at the interval's end, as in (11))."""
    Q, R = np.asarray(WEIGHTS.Q), np.asarray(WEIGHTS.R)
    stage = DT * (Q @ z_next[:5] ** 2 + R @ np.asarray(u) ** 2)
    return ingredient.penalty(z_next[:5], []) - ingredient.penalty(z[:5], []) + stage


@pytest.mark.parametrize("name", sorted(GRAPHS))
def test_the_designed_formation_weight_makes_the_team_decrease_and_a_quarter_of_it_does_not(name):
    graph = GRAPHS[name]
    t = design(WEIGHTS, graph, DT, U_O)
    A, B = linearised(DT, U_O)
    args = (A, B, t.gains, t.P, WEIGHTS, graph, DT, t.formation_gain)
    assert team_decrease(*args, t.formation_weight) <= 1e-12  # (13) with the coupling term, linearised team
    assert team_decrease(*args, t.formation_weight / 4) > 0  # the check can fail: half the bisected weight
    # the consensus contracts every mode of the formation error without overshoot
    lam = np.linalg.eigvalsh(graph.laplacian())
    assert 0 < t.formation_gain * DT * lam[-1] <= 0.5 + 1e-12


def test_the_terminal_controller_decreases_v_by_the_stage_cost_on_the_prediction_model():
    """One robot without neighbours, the nonlinear prediction model, 200 random states near the
    formation on a straight path: V(next) + dt L <= V (the local part of (13), with its margin)."""
    t = design(WEIGHTS, GRAPHS["chain-3"], DT, U_O)
    F = Discretisation(DT).function()
    rng = np.random.default_rng(0)
    kl = np.zeros(3)
    worst = -np.inf
    for _ in range(200):
        z = np.r_[rng.normal(scale=[0.01, 0.01, 0.02, 0.02, 0.01]), 1.0]
        u = t.control(z, 0.0, kl, 0.0, U_O, DT)
        z_next = np.asarray(F(z, u, kl, 0.0, U_O)).ravel()
        worst = max(worst, step_cost(t, z, u, z_next) / t.penalty(z[:5], []))
    assert worst < 0
    # a step that does nothing (the robot keeps its errors) does not decrease V: the check can fail
    z = np.r_[0.01, 0.01, 0.0, 0.0, 0.0, 1.0]
    assert step_cost(t, z, np.zeros(4), np.asarray(F(z, np.zeros(4), kl, 0.0, U_O)).ravel()) > 0


def test_the_papers_terminal_ingredient_does_not_pay_for_the_formation_error():
    """At the formation's pose but 5 mm off in s, the paper's u^L leaves the formation error as it is:
    the tail's coupling cost dt W e^2 stays, V has no s term, so (13) fails; the designed one pays."""
    W, e = WEIGHTS.W, 0.005
    p = paper(WEIGHTS)
    assert p.formation_weight == 0.0 and not p.consensus
    assert np.count_nonzero(p.gains) == 4 and np.count_nonzero(p.P - np.diag(np.diag(p.P))) == 0
    F = Discretisation(DT).function()
    z = np.zeros(6)
    u = p.control(z, e, np.zeros(3), 0.0, U_O, DT)
    z_next = np.asarray(F(z, u, np.zeros(3), 0.0, U_O)).ravel()
    assert z_next[5] == pytest.approx(U_O * DT)  # the virtual vehicle runs at u_o: e unchanged
    assert step_cost(p, z, u, z_next) + DT * W * e**2 > 0
    # the designed consensus moves it back (e_sum > 0: robot ahead of its neighbour, slower)
    t = design(WEIGHTS, GRAPHS["chain-3"], DT, U_O)
    u = t.control(z, e, np.zeros(3), 0.0, U_O, DT)
    z_next = np.asarray(F(z, u, np.zeros(3), 0.0, U_O)).ravel()
    assert z_next[5] < U_O * DT


def test_the_ingredient_follows_the_weights_and_refuses_an_unknown_name():
    graph = GRAPHS["chain-3"]
    assert terminal_ingredient(Weights(terminal="paper").resolve(CONFIG), graph, DT, U_O).formation_weight == 0.0
    lqr = terminal_ingredient(WEIGHTS, graph, DT, U_O)
    assert lqr.consensus and lqr.formation_weight > 0
    alone = terminal_ingredient(WEIGHTS, FormationGraph(1, ()), DT, U_O)  # no edge: no formation part
    assert alone.formation_gain == alone.formation_weight == 0.0 and alone.consensus
    no_w = terminal_ingredient(Weights(W=0.0).resolve(CONFIG), graph, DT, U_O)
    assert no_w.formation_weight == 0.0
    with pytest.raises(ValueError, match="terminal: expected one of"):
        Weights(terminal="lyapunov")


def team_step_cost(t, graph, Z, kl, q):
    """``sum_i V_i(next) - V_i + dt L_i`` for the whole team on the nonlinear prediction model, each robot
    acting on its neighbours' current ``s`` (the stage cost with its coupling term at the interval's end)."""
    F = Discretisation(DT).function()
    Qw, Rw, W = np.asarray(WEIGHTS.Q), np.asarray(WEIGHTS.R), WEIGHTS.W
    nbrs = [[] for _ in range(graph.n)]
    for i, j, p in graph.edges:
        nbrs[i].append((j, p))
        nbrs[j].append((i, -p))

    def errors(Z, i):
        return np.array([Z[i, 5] - Z[j, 5] + p for j, p in nbrs[i]])

    Zn, total = np.empty_like(Z), 0.0
    for i in range(graph.n):
        u = t.control(Z[i], errors(Z, i).sum(), kl, q[i], U_O, DT)
        Zn[i] = np.asarray(F(Z[i], u, kl, q[i], U_O)).ravel()
        total += DT * (Rw @ np.asarray(u) ** 2) - t.penalty(Z[i, :5], errors(Z, i))
    for i in range(graph.n):
        e = errors(Zn, i)
        total += t.penalty(Zn[i, :5], e) + DT * (Qw @ Zn[i, :5] ** 2 + W * e @ e)
    return total, sum(t.penalty(Z[i, :5], errors(Z, i)) for i in range(graph.n))


@pytest.mark.parametrize("name", ["chain-3", "star-5"])
@pytest.mark.parametrize("kappa", [0.0, 0.5])
def test_the_team_decreases_v_by_its_stage_cost_on_the_nonlinear_model(name, kappa):
    """(13) with the coupling term for the whole team, without team_decrease: random states near the
    formation (pose errors of a few cm, spacing errors of a few cm), on a straight path and on a curve
    of radius 2 m with lateral offsets; with a quarter of the designed formation weight one fails."""
    graph = GRAPHS[name]
    t = design(WEIGHTS, graph, DT, U_O)
    rng = np.random.default_rng(1)
    kl = np.array([kappa, 0.0, 0.0])
    offsets = np.zeros(graph.n)
    for i, j, p in graph.edges:  # place the virtual vehicles along a spanning tree: s_i - s_j = -p_ij
        offsets[j] = offsets[i] + p
    worst = -np.inf
    for _ in range(300):
        q = rng.uniform(-0.4, 0.4, graph.n) if kappa else np.zeros(graph.n)
        Z = np.column_stack(
            [rng.normal(scale=s, size=graph.n) for s in (0.01, 0.01, 0.02, 0.02, 0.01)]
            + [5.0 + offsets + rng.normal(scale=0.02, size=graph.n)]
        )
        change, v = team_step_cost(t, graph, Z, kl, q)
        worst = max(worst, change / v)
    assert worst < 0
    # the check can fail: with a quarter of the weight the linearised team's worst direction (its
    # (x_e, eta, s) per robot, 1 cm at most) does not decrease on the nonlinear model either
    weak = replace(t, formation_weight=t.formation_weight / 4)
    A, B = linearised(DT, U_O)
    vals, vecs = np.linalg.eigh(
        team_matrix(A, B, t.gains, t.P, WEIGHTS, graph, DT, t.formation_gain, weak.formation_weight)
    )
    assert vals[-1] > 0
    Z = np.zeros((graph.n, 6))
    Z[:, [0, 4, 5]] = 0.01 * vecs[:, -1].reshape(graph.n, 3) / np.abs(vecs[:, -1]).max()
    Z[:, 5] += 5.0 + offsets
    assert team_step_cost(weak, graph, Z, kl, np.zeros(graph.n))[0] > 0


def test_a_terminal_controller_that_does_not_decrease_v_is_refused(monkeypatch):
    """The design's own check: with the gains zeroed (the robot keeps its errors) no formation weight
    pays for the stage cost, with or without neighbours."""
    from controllers.nmpc import terminal

    lqr = terminal._lqr
    monkeypatch.setattr(terminal, "_lqr", lambda *a, **k: (0.0 * lqr(*a, **k)[0], lqr(*a, **k)[1]))
    with pytest.raises(ValueError, match="no formation weight makes the terminal controller decrease V"):
        design(WEIGHTS, GRAPHS["chain-3"], DT, U_O)
    with pytest.raises(ValueError, match="the terminal controller does not decrease V"):
        design(WEIGHTS, FormationGraph(1, ()), DT, U_O)


@pytest.mark.parametrize("W", [0.05, 0.0])
def test_the_design_pays_for_the_virtual_vehicles_input_cost(W):
    """A large R_1 (the virtual vehicle's input, u_1 = eta + dt u_4 / 2 along the path) is part of the
    along-path design: (13) still holds for the team, with or without the formation weight."""
    weights = Weights(R=(1.0, 1e-5, 1e-5, 5e-6), W=W).resolve(CONFIG)
    graph = GRAPHS["triangle"]
    t = design(weights, graph, DT, U_O)
    A, B = linearised(DT, U_O)
    assert team_decrease(A, B, t.gains, t.P, weights, graph, DT, t.formation_gain, t.formation_weight) <= 1e-12
