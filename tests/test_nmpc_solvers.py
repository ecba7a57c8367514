"""The NMPC's solver calls: buffered CasADi functions and the hand-off from the SQP to IPOPT."""

import casadi as ca
import numpy as np
import pytest

from controllers import DistributedNMPC
from controllers.nmpc.buffers import Buffered
from controllers.nmpc.options import SqpOptions
from formation_env import parallel_env


def test_a_buffered_function_computes_what_a_plain_call_does_in_place():
    x, y = ca.SX.sym("x", 3), ca.SX.sym("y", 2)
    f = ca.Function("f", [x, y], [ca.sin(x) * ca.sum1(y), ca.vertcat(x[0] * y[1], ca.dot(x, x))])
    b = Buffered(f)
    rng = np.random.default_rng(0)
    for _ in range(3):  # the same arrays are read and written again on every call
        xv, yv = rng.normal(size=3), rng.normal(size=2)
        b.inputs[0][:], b.inputs[1][:] = xv, yv
        out = b()
        expected = f(xv, yv)
        for got, want in zip(out, expected):
            np.testing.assert_allclose(got, np.asarray(want).ravel(), rtol=1e-15)
    shared = Buffered(f, inputs=b.inputs)  # two functions can share their input arrays
    assert shared.inputs[0] is b.inputs[0]
    np.testing.assert_allclose(shared()[1], b.outputs[1], rtol=0)


def test_a_buffered_function_refuses_arrays_that_do_not_fit():
    x = ca.SX.sym("x", 3)
    f = ca.Function("twice", [x], [2 * x])
    with pytest.raises(ValueError, match="twice: input 0 needs a contiguous float64 array of 3"):
        Buffered(f, inputs=[np.zeros(4)])
    with pytest.raises(ValueError, match="twice: input 0 needs"):
        Buffered(f, inputs=[np.zeros(3, dtype=np.float32)])
    with pytest.raises(ValueError, match="twice: expected 1 output arrays, got 2"):
        Buffered(f, outputs=[np.zeros(3), np.zeros(3)])


def first_update(policy, env):
    """Every robot's solve of the first update, with the problem and arguments it was given."""
    obs, _ = env.reset(seed=0)
    policy.reset(seed=0)
    captured = []
    for problem in {id(r.problem): r.problem for r in policy.robots}.values():
        solve = problem.solve

        def spy(*args, _solve=solve, _problem=problem):
            sol = _solve(*args)
            captured.append((_problem, args, sol))
            return sol

        problem.solve = spy
    policy.act(obs)
    return captured


def test_an_sqp_stopped_by_its_cap_hands_its_iterate_to_a_warm_started_ipopt():
    """The first update from the start-up transient needs more than 3 SQP iterations: IPOPT, warm-started
    from the SQP's last iterate and multipliers, solves it, to the cost IPOPT alone reaches."""
    env = parallel_env(max_steps=3)
    policy = DistributedNMPC(env, sqp=SqpOptions(max_iter=3))

    def cold(*args, **kwargs):
        raise AssertionError("the cold-start IPOPT ran")

    for r in policy.robots:
        r.problem.rescue = cold  # only the warm hand-off may solve
    captured = first_update(policy, env)
    reference = DistributedNMPC(env, solver="ipopt")
    assert len(captured) == 3
    for problem, args, sol in captured:
        assert sol.rescued and sol.success and sol.iterations > 3
        ipopt = next(r.problem for r in reference.robots if r.problem.n_slots == problem.n_slots)
        alone = ipopt.solve(*args[:5])
        assert alone.success and sol.cost == pytest.approx(alone.cost, rel=1e-4)
        np.testing.assert_allclose(sol.z, alone.z, atol=1e-4)
    assert all(s["rescues"] == 1 and s["failures"] == 0 for s in policy.stats.values())


def test_a_failed_warm_hand_off_falls_back_to_the_cold_start_ipopt():
    env = parallel_env(max_steps=3)
    policy = DistributedNMPC(env, sqp=SqpOptions(max_iter=3))

    def broken(*args, **kwargs):
        raise RuntimeError("warm IPOPT exploded")

    for r in policy.robots:
        r.problem.solver = broken  # the warm-started IPOPT (also the hand-off's) raises
    captured = first_update(policy, env)
    assert all(sol.rescued and sol.success for _, _, sol in captured)
    assert all(s["rescues"] == 1 and s["failures"] == 0 for s in policy.stats.values())


def test_the_parameters_of_the_policy_s_arrays_are_packed_as_the_layout_packs_them():
    problem = DistributedNMPC(parallel_env(), horizon=4).robots[1].problem  # robot 1: two neighbour slots
    rng = np.random.default_rng(3)
    H1, D = problem.horizon + 1, problem.n_slots
    fields = dict(
        q=0.3,
        u_o=0.4,
        kappa_lin=rng.normal(size=(3, H1)),
        s_own=rng.normal(size=H1),
        mask=np.array([1.0, 0.0]),
        p_ij=rng.normal(size=D),
        s_nb=rng.normal(size=(H1, D)),
    )
    fast = problem.parameters(**fields)
    np.testing.assert_array_equal(fast, problem.layout.pack(**fields))
    lists = {k: np.asarray(v).tolist() for k, v in fields.items()}  # not numpy arrays: the checked path
    np.testing.assert_array_equal(problem.parameters(**lists), fast)
    with pytest.raises(ValueError, match="s_nb needs 5x2"):
        problem.parameters(**{**fields, "s_nb": np.zeros((H1, 3))})
