"""The NMPC's compiled kernels against the numpy code they replaced (kept here as references), bit for bit."""

import math

import numpy as np
import pytest

from controllers import DistributedNMPC
from controllers.nmpc import kernels
from controllers.nmpc.model import NU, NX, S
from formation_env import parallel_env
from formation_env.core.model.kinematics import WheelGeometry, twist_between
from formation_env.core.model.reference_paths import Circle, Line

H = 3


def closed_path():
    return Circle(2.0)  # circumference 4 pi: s wraps at 12.566...


def ref_kappa_lin(path, s):
    h, n = 1e-3, len(s)
    k = path.evaluate(np.concatenate([s, s - h, s + h]))[:, 3]
    return np.stack([k[:n], (k[2 * n :] - k[n : 2 * n]) / (2 * h), s])


def ref_unwrap(path, s, s_ref):
    """Point by point: the first next to ``s_ref``, each later one next to the one before."""
    if not path.closed:
        return np.asarray(s)
    out, prev = [], s_ref
    for v in s:
        prev = prev + float(path.wrap_difference(v - prev))
        out.append(prev)
    return np.array(out)


@pytest.mark.parametrize("path", [closed_path(), Line(30.0)], ids=["closed", "open"])
def test_packed_parameters_are_the_layout_s_with_the_unwrap_and_unused_slots_zero(path):
    problem = DistributedNMPC(parallel_env(), horizon=H).robots[1].problem  # two neighbour slots
    rng = np.random.default_rng(1)
    L, s_ref = path.length, path.length - 0.05  # next to the wrap of a closed path
    s_guess = s_ref + 0.06 * np.arange(H + 1)  # runs on past L
    own = np.mod(s_guess + 0.01, L)  # the robot's own message, wrapped
    nb = np.stack([np.mod(s_ref - 0.4 + 0.06 * np.arange(H + 1), L), rng.normal(size=H + 1)])
    mask, p_ij = np.array([1.0, 0.0]), np.array([0.4, -0.7])  # slot 1 empty: whatever it holds is ignored
    for unwrap_own in (True, False):
        out = np.full(problem.n_p, np.nan)
        kernels.pack_parameters(0.3, 0.5, s_guess, own, unwrap_own, mask, p_ij, nb, s_ref, out, *path.tables)
        expected = problem.layout.pack(
            q=0.3,
            u_o=0.5,
            kappa_lin=ref_kappa_lin(path, s_guess),
            s_own=ref_unwrap(path, own, s_ref) if unwrap_own else own,
            mask=mask,
            p_ij=p_ij * mask,
            s_nb=np.column_stack([ref_unwrap(path, nb[0], s_ref), np.zeros(H + 1)]),
        )
        np.testing.assert_array_equal(out, expected)
    with pytest.raises(ValueError, match="pack_parameters: shapes"):
        kernels.pack_parameters(0.3, 0.5, s_guess, own, True, mask, p_ij, nb.T.copy(), s_ref, out, *path.tables)


def test_trajectories_longer_than_half_a_lap_are_packed_as_one_continuous_run():
    """Unwrapped point by point, a horizon past half a lap (here 1.5 laps) stays continuous; unwrapped
    next to the robot's own arc length alone, its far points would land a lap back."""
    path, horizon = Circle(0.6), 80  # 3.77 m a lap, 0.07 m a step: 5.6 m in all
    problem = DistributedNMPC(parallel_env(path=path, offsets=(-0.1, 0.1, -0.1)), horizon=horizon).robots[1].problem
    L, step = path.length, 0.07
    s_ref = 0.3
    run = s_ref + step * np.arange(horizon + 1)  # what the trajectories are, continuous
    wrapped = np.mod(run, L)  # as a message may carry them
    nb = np.stack([np.mod(run - 0.4, L), np.mod(run + 0.4, L)])
    out = np.empty(problem.n_p)
    kernels.pack_parameters(
        0.1, 0.5, run, wrapped, True, np.ones(2), np.array([0.4, -0.4]), nb, s_ref, out, *path.tables
    )
    expected = problem.layout.pack(
        q=0.1,
        u_o=0.5,
        kappa_lin=ref_kappa_lin(path, run),
        s_own=run,
        mask=np.ones(2),
        p_ij=np.array([0.4, -0.4]),
        s_nb=np.column_stack([run - 0.4, run + 0.4]),
    )
    np.testing.assert_allclose(out, expected, rtol=0.0, atol=1e-9)


def test_kappa_lin_is_the_central_difference_of_the_path_s_curvature():
    path = closed_path()
    s = np.array([0.0, 3.0, path.length - 1e-4])
    out = np.empty((3, 3))
    kernels.kappa_lin(s, out, *path.tables)
    np.testing.assert_array_equal(out, ref_kappa_lin(path, s))


@pytest.mark.parametrize("shift", [1, 2])
def test_the_warm_start_is_the_shifted_plan_with_its_tail_moved_next_to_the_measurement(shift):
    rng = np.random.default_rng(shift)
    plan_z, plan_u = rng.normal(size=(NX, H + 1)), rng.normal(size=(NU, H))
    tail_z, tail_u = rng.normal(size=(NX, shift + 1)), rng.normal(size=(NU, shift))
    z0 = rng.normal(size=NX)
    z, u = np.empty((NX, H + 1)), np.empty((NU, H))
    kernels.shift_plan(plan_z, plan_u, tail_z, tail_u, z0, z, u)
    ref_z = np.hstack([plan_z[:, shift:], tail_z[:, 1:]])
    ref_u = np.hstack([plan_u[:, shift:], tail_u])
    ref_z[S] += z0[S] - ref_z[S, 0]
    ref_z[:, 0] = z0
    np.testing.assert_array_equal(z, ref_z)
    np.testing.assert_array_equal(u, ref_u)
    with pytest.raises(ValueError, match="shift_plan"):  # a tail as long as the horizon leaves nothing to shift
        kernels.shift_plan(plan_z, plan_u, rng.normal(size=(NX, H + 2)), rng.normal(size=(NU, H + 1)), z0, z, u)


def test_solver_inputs_and_read_back_go_through_the_stage_wise_decision_vector():
    problem = DistributedNMPC(parallel_env(), horizon=H).robots[0].problem
    rng = np.random.default_rng(2)
    z0, guess_z, guess_u = rng.normal(size=NX), rng.normal(size=(NX, H + 1)), rng.normal(size=(NU, H))
    params = rng.normal(size=problem.n_p)
    w0, p, lbx, ubx, lbg, ubg, lam_x0, lam_g0 = inputs = [a.copy() for a in problem._in]
    kernels.write_inputs(z0, params, guess_z, guess_u, 0.25, kernels.EMPTY, kernels.EMPTY, problem._compat, *inputs)
    stride = NX + NU
    ref_w = np.concatenate([np.concatenate([guess_z[:, k], guess_u[:, k]]) for k in range(H)] + [guess_z[:, H]])
    ref_w[:NX] = z0
    np.testing.assert_array_equal(w0, ref_w)
    np.testing.assert_array_equal(p, params)
    np.testing.assert_array_equal(lbx[:NX], z0)
    np.testing.assert_array_equal(ubx[:NX], z0)
    assert np.all(lbg[problem._compat] == -0.25) and np.all(ubg[problem._compat] == 0.25)
    assert not lam_x0.any() and not lam_g0.any()
    lam = rng.normal(size=lam_x0.size), rng.normal(size=lam_g0.size)
    kernels.write_inputs(z0, params, guess_z, guess_u, np.inf, *lam, problem._compat, *inputs)
    np.testing.assert_array_equal(lam_x0, lam[0])
    np.testing.assert_array_equal(lam_g0, lam[1])
    assert np.all(ubg[problem._compat] == np.inf)
    with pytest.raises(ValueError, match="write_inputs"):
        kernels.write_inputs(z0, params[:-1], guess_z, guess_u, 0.1, *lam, problem._compat, *inputs)

    z_beyond, u_beyond = rng.normal(size=NX), rng.normal(size=NU)
    w, z, u = np.empty_like(w0), np.empty((NX, H + 1)), np.empty((NU, H))
    lx, lg, tail_z, tail_u = np.empty_like(lam_x0), np.empty_like(lam_g0), np.empty((NX, 2)), np.empty((NU, 1))
    out = (w, z, u, lx, lg, tail_z, tail_u)
    assert kernels.read_solution(w0, lam[0], lam[1], z_beyond, u_beyond, *out)
    np.testing.assert_array_equal(w, w0)
    np.testing.assert_array_equal(z, np.column_stack([w0[k * stride : k * stride + NX] for k in range(H + 1)]))
    np.testing.assert_array_equal(u, np.column_stack([w0[k * stride + NX : (k + 1) * stride] for k in range(H)]))
    np.testing.assert_array_equal(tail_z, np.column_stack([z[:, -1], z_beyond]))
    np.testing.assert_array_equal(tail_u[:, 0], u_beyond)
    np.testing.assert_array_equal(lx, lam[0])
    lam[1][3] = np.nan
    assert not kernels.read_solution(w0, lam[0], lam[1], z_beyond, u_beyond, *out)


def ref_action(path, geometry, z, q, dt, limit, s_dot_max):
    """The plan-to-action step as it was in numpy and Python scalars: (action, saturated)."""

    def pose(zk, x_p, y_p, th_p):
        c, s = math.cos(th_p), math.sin(th_p)
        x_r, y_r = x_p - q * s, y_p + q * c
        return x_r + c * zk[0] - s * zk[1], y_r + s * zk[0] + c * zk[1], th_p + zk[3]

    z0, z1 = z[:, 0].tolist(), z[:, 1].tolist()
    (x_0, y_0, th_0, _), (x_1, y_1, th_1, _) = path.evaluate(z[S, :2]).tolist()
    u, v, omega = twist_between(*pose(z0, x_0, y_0, th_0), *pose(z1, x_1, y_1, th_1), dt)
    wheels = [m0 * u + m1 * v + m2 * omega for m0, m1, m2 in geometry.matrix.tolist()]
    saturated = max(abs(w) for w in wheels) > limit
    if saturated:
        wheels = geometry.saturate(np.array(wheels)).tolist()
    s_dot = (z1[S] - z0[S]) / dt
    a = [*(w / limit for w in wheels), 2.0 * s_dot / s_dot_max - 1.0]
    return np.array([min(1.0, max(-1.0, x)) for x in a], dtype=np.float32), saturated


def test_the_plan_s_action_is_the_logarithm_through_eq_6_as_before():
    path, geometry = closed_path(), WheelGeometry(np.pi / 6, 0.2, 1.9)
    rng = np.random.default_rng(4)
    saturated_seen = 0
    for trial in range(200):
        z = np.zeros((NX, H + 1))
        z[:5] = rng.normal(size=(5, H + 1)) * [[0.05], [0.05], [0.2], [0.2], [0.1]] * (1 + 10 * (trial % 4 == 0))
        z[S] = path.length - 0.1 + np.cumsum(rng.uniform(0.0, 0.12, size=H + 1))  # across the wrap
        out = np.empty(4, dtype=np.float32)
        flag = kernels.plan_action(z, 0.4, 0.12, geometry.matrix, 1.9, 1.0, out, *path.tables)
        expected, saturated = ref_action(path, geometry, z, 0.4, 0.12, 1.9, 1.0)
        np.testing.assert_array_equal(out, expected)
        assert flag == int(saturated)
        saturated_seen += saturated
    assert 0 < saturated_seen < 200
    z[0, 1] = np.nan
    assert kernels.plan_action(z, 0.4, 0.12, geometry.matrix, 1.9, 1.0, out, *path.tables) == -1


def test_the_measurement_is_the_error_state_and_the_arc_length():
    obs = np.arange(12, dtype=np.float32) / 7
    z = np.empty(NX)
    assert kernels.measure(obs, 7, 10.0, z)
    np.testing.assert_array_equal(z, np.concatenate([obs[:5].astype(np.float64), [np.float64(obs[7]) * 10.0]]))
    obs[7] = np.inf
    assert not kernels.measure(obs, 7, 10.0, z)
    with pytest.raises(ValueError, match="too short"):
        kernels.measure(obs[:7], 7, 10.0, z)
