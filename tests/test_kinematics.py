"""Analytic checks of eq. (5), (6) and (9)."""

import numpy as np
import pytest

from formation_env.core.model.kinematics import WheelGeometry, error_dynamics, integrate_pose
from formation_env.core.model.layout import ERROR_STATE, KAPPA, PHI_E


def test_wheel_matrix_cases():
    g = WheelGeometry(alpha=np.pi / 6, wheel_base=0.2)
    np.testing.assert_allclose(g.wheels_from_twist([0.0, 0.0, 2.0]), [0.4, 0.4, 0.4])  # spin: L_w omega
    np.testing.assert_allclose(g.wheels_from_twist([1.0, 0.0, 0.0]), [np.cos(np.pi / 6), -np.cos(np.pi / 6), 0.0])
    np.testing.assert_allclose(g.wheels_from_twist([0.0, 1.0, 0.0]), [0.5, 0.5, -1.0])
    twist = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(g.twist_from_wheels(g.wheels_from_twist(twist)), twist, atol=1e-12)


def test_saturation_keeps_direction_and_limit():
    g = WheelGeometry(wheel_speed_limit=1.9)
    wheels = np.array([[3.8, -1.0, 0.5], [0.1, 0.2, -0.3]])
    out = g.saturate(wheels)
    np.testing.assert_allclose(out[0], wheels[0] / 2.0)
    np.testing.assert_allclose(out[1], wheels[1])


def test_straight_motion_and_pure_rotation():
    pose = np.array([1.0, 2.0, np.pi / 2])
    np.testing.assert_allclose(integrate_pose(pose, np.array([0.5, 0.0, 0.0]), 2.0), [1.0, 3.0, np.pi / 2], atol=1e-12)
    np.testing.assert_allclose(integrate_pose(pose, np.array([0.0, 0.0, 1.0]), 0.5), [1.0, 2.0, np.pi / 2 + 0.5])


def test_constant_twist_runs_a_circle_of_radius_u_over_omega():
    u, v, w = 0.4, 0.3, 0.8  # speed 0.5 m/s, radius 0.625 m
    radius = np.hypot(u, v) / w
    pose = np.zeros(3)
    period = 2 * np.pi / w
    traj = [pose]
    for _ in range(40):
        pose = integrate_pose(pose, np.array([u, v, w]), period / 40)
        traj.append(pose)
    traj = np.array(traj)
    np.testing.assert_allclose(traj[-1], [0.0, 0.0, 2 * np.pi], atol=1e-12)  # back to the start after one turn
    centre = traj[:-1, :2].mean(axis=0)  # 40 evenly spaced points of the circle
    np.testing.assert_allclose(np.hypot(*(traj[:, :2] - centre).T), radius, atol=1e-9)


def test_exact_integration_matches_fine_euler():
    rng = np.random.default_rng(1)
    pose0, twist = rng.normal(size=3), rng.normal(size=3)
    pose = pose0.copy()
    for _ in range(20000):
        th = pose[2]
        pose = pose + 1e-5 * np.array(
            [np.cos(th) * twist[0] - np.sin(th) * twist[1], np.sin(th) * twist[0] + np.cos(th) * twist[1], twist[2]]
        )
    np.testing.assert_allclose(integrate_pose(pose0, twist, 0.2), pose, atol=1e-5)


def test_error_dynamics_on_a_straight_path():
    # kappa = 0: xe' = u_f cos(phi_e) - l_dot + u1 ... with l_dot = u_f cos(phi_e) - u1, x_e' = u1
    xe = (0.1, -0.2, 0.3, 0.1, 0.05)
    ue = (0.2, -0.1, 0.3, 0.01)
    rates, s_dot = error_dynamics(xe, ue, kappa_p=0.0, q=0.4, u_o=0.4)
    u_f = 0.45
    assert rates[0] == pytest.approx(0.2)
    assert rates[1] == pytest.approx(u_f * np.sin(0.3))
    assert rates[2:] == pytest.approx((-0.1, 0.3, 0.01))
    assert s_dot == pytest.approx(u_f * np.cos(0.3) - 0.2)


def test_error_dynamics_match_the_simulated_robot():
    """Eq. (7)-(9) against eq. (5) and (1): finite differences of a simulated robot's error state."""
    from formation_env import make_config
    from formation_env.core.sim import FormationSim

    q, u_o, dt, s_dot = 0.3, 0.4, 1e-5, 0.45
    sim = FormationSim(make_config(n_robots=1, offsets=(q,), edges=(), speed=u_o, dt=dt))
    rng = np.random.default_rng(3)
    for _ in range(5):
        s0 = rng.uniform(0, sim.path.length)
        ref = sim.path.evaluate(s0)
        pose = np.array([ref[0] - q * np.sin(ref[2]) + 0.05, ref[1] + q * np.cos(ref[2]) - 0.04, ref[2] + 0.1])
        twist = np.array([0.35, 0.05, 0.3]) * rng.uniform(0.5, 1.5)
        action = np.concatenate([sim.geometry.wheels_from_twist(twist) / 1.9, [2 * s_dot / 0.8 - 1]])
        o0 = sim.reset([{"poses": pose, "s": s0, "twists": twist}]).obs[0, 0].copy()
        o1 = sim.step(action[None, None]).obs[0, 0]
        fd = (o1[ERROR_STATE] - o0[ERROR_STATE]) / dt
        kappa = o0[KAPPA]
        l_dot = s_dot * (1 - q * kappa)  # eq. (4)
        u_f = np.hypot(*twist[:2])
        u1 = u_f * np.cos(o0[PHI_E]) - l_dot  # eq. (8)
        u2 = twist[2] - kappa / (1 - q * kappa) * l_dot  # phi_dot - k(l) l_dot, phi_dot = omega here
        u3 = twist[2] - kappa * s_dot  # omega - omega_r along the virtual vehicle's motion
        rates, s_rate = error_dynamics(tuple(o0[ERROR_STATE]), (u1, u2, u3, 0.0), kappa, q, u_o)
        np.testing.assert_allclose(fd[:4], rates[:4], atol=1e-3)
        assert s_rate == pytest.approx(s_dot, abs=1e-9)
