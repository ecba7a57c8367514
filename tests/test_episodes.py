"""The compiled episode step (autoresets inside the kernel) and the tracked projection onto the path.

``FormationBatch.step_episodes`` must give what ``step`` then ``reset`` of the restarting copies give,
for one scenario (covered against Gymnasium's sync mode in ``test_vector``) and for a pool; its
restarts must draw from each copy's own generator exactly what ``Generator.random`` draws. The
projection the metrics read is tracked by Newton's method: it must be the closest point of the path,
fall back to the scan where Newton is not trusted, stay inside the window a reset searches, and
leave a local closest point on another branch for the robot's own.
"""

import copy

import numpy as np
import pytest

from formation_env.batch import FormationBatch
from formation_env.core.kernels.episodes import N_INFO
from formation_env.core.kernels.physics import RESET_WINDOW
from formation_env.core.model.injected_faults import FaultConfig
from formation_env.core.model.layout import CROSS_TRACK_ERROR
from formation_env.core.model.reference_paths import Circle, make_path
from formation_env.core.sim import FormationSim
from formation_env.scenarios import make_config
from formation_env.splits import train_pool


def pool_configs():
    return [
        make_config(max_steps=9, max_tracking_error=0.7),
        make_config(path=Circle(1.5), max_steps=14, max_tracking_error=0.9, termination_penalty=3.0),
        make_config(path=make_path("figure8"), max_steps=11, speed=0.3, max_tracking_error=0.8),
    ]


@pytest.mark.parametrize("pool", [False, True], ids=["one-scenario", "pool"])
def test_episode_steps_equal_step_then_reset(pool):
    configs = pool_configs() if pool else pool_configs()[0]
    fused, manual = (FormationBatch(configs, 7) for _ in range(2))
    for b in (fused, manual):
        b.reset(seeds=list(range(40, 47)))
    rng = np.random.default_rng(3)
    due = np.zeros(7, dtype=bool)
    ends = 0
    for _ in range(60):
        actions = rng.uniform(-1, 1, (7, fused.n, 4))
        fused.step_episodes(actions)
        manual.step(actions)
        if due.any():
            manual.reset(np.flatnonzero(due))
        due = manual.terminated | manual.truncated
        ends += due.sum()
        np.testing.assert_array_equal(fused.restart, due)
        np.testing.assert_array_equal(fused.reward_sum, manual.reward.sum(axis=1))
        for name in ("obs", "reward", "terminated", "truncated", "steps", "penalty", "scenario"):
            np.testing.assert_array_equal(getattr(fused, name), getattr(manual, name), err_msg=name)
        np.testing.assert_array_equal(fused.sim.pose, manual.sim.pose)
    assert ends > 10 and fused.terminated.dtype == np.bool_
    if pool:
        assert len(set(fused.scenario.tolist())) > 1


def test_restarts_draw_from_the_copy_generator():
    batch = FormationBatch(make_config(), 3)
    batch.reset(seeds=[1, 2, 3])
    batch.restart[1] = True
    batch.step_episodes(np.zeros((3, batch.n, 4)))
    reference = np.random.default_rng(2)
    reference.random(4 * batch.n)  # the first reset's draws
    poses, s = FormationSim(make_config()).initial_arrays([reference])  # the restart's
    np.testing.assert_array_equal(batch.sim.pose[1], poses[0])
    np.testing.assert_array_equal(batch.sim.s[1], s[0])
    assert batch.rngs[1].random() == reference.random()  # the generator carries on from there
    assert batch.steps.tolist() == [1, 0, 1] and not batch.restart.any()


def test_python_path_fills_the_given_arrays_and_sums_robots_in_order():
    # faults take the Python path; 8 robots, where np.sum would add pairwise
    cfg = train_pool(8, size=1, first_seed=0)[0].config(faults=FaultConfig(pose_noise=0.01), max_tracking_error=0.8)
    batch = FormationBatch(cfg, 4)
    batch.reset(seeds=[1, 2, 3, 4])
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(30):
        obs, info = np.empty(batch.obs.shape, dtype=np.float32), np.empty((N_INFO, 4, batch.n))
        batch.step_episodes(rng.uniform(-1, 1, (4, batch.n, 4)), obs, info)
        np.testing.assert_array_equal(obs, batch.obs)
        np.testing.assert_array_equal(info, batch.info_block())
        assert batch.reward_sum.tolist() == [sum(row) for row in batch.reward.tolist()]
        ends += batch.restart.sum()
    assert ends > 0


def test_a_copied_batch_draws_from_generators_of_its_own():
    batch = FormationBatch(make_config(), 3)
    batch.reset(seeds=[1, 2, 3])
    twin = copy.deepcopy(batch)
    before = [rng.bit_generator.state for rng in batch.rngs]
    twin.restart[:] = True
    twin.step_episodes(np.zeros((3, batch.n, 4)))  # restarts: draws from the twin's generators
    assert [rng.bit_generator.state for rng in batch.rngs] == before
    assert [rng.bit_generator.state for rng in twin.rngs] != before
    batch.restart[:] = True
    batch.step_episodes(np.zeros((3, batch.n, 4)))
    np.testing.assert_array_equal(batch.obs, twin.obs)  # the same draws, from the same states


def test_step_episodes_checks_its_arrays():
    batch = FormationBatch(make_config(), 2)
    batch.reset(seeds=[1, 2])
    with pytest.raises(ValueError, match="actions: expected shape"):
        batch.step_episodes(np.zeros((2, batch.n, 3)))
    with pytest.raises(ValueError, match="obs: expected a C-contiguous float32"):
        batch.step_episodes(np.zeros((2, batch.n, 4)), obs=np.zeros(batch.obs.shape))
    with pytest.raises(ValueError, match="info: expected"):
        batch.step_episodes(np.zeros((2, batch.n, 4)), info=np.zeros((N_INFO, 2, batch.n + 1)))


def test_step_episodes_needs_every_copy_reset():
    batch = FormationBatch(make_config(), 2)
    with pytest.raises(RuntimeError, match="reset"):
        batch.step_episodes(np.zeros((2, batch.n, 4)))


def closed_loop_poses(cfg, steps=40, every=8):
    """The sim of ``cfg`` (2 copies) under random actions, yielded every ``every`` steps with its outputs."""
    sim = FormationSim(cfg, batch=2)
    out = sim.reset(sim.initial_states([np.random.default_rng(k) for k in range(2)]))
    rng = np.random.default_rng(0)
    for step in range(steps):
        out = sim.step(rng.uniform(-0.6, 0.6, (2, sim.n, 4)), out=out)
        if step % every == 0:
            yield sim, out


def test_tracked_projection_is_the_closest_point_of_a_circle():
    # the closest point of a circle about the origin is at the robot's polar angle (s = r * angle)
    radius = 1.5
    cfg = make_config(path=Circle(radius), offsets=(0.0, 0.3, -0.3), max_tracking_error=5.0)
    for sim, out in closed_loop_poses(cfg):
        x, y = sim.pose[..., 0], sim.pose[..., 1]
        s_true = sim.path.wrap(radius * np.arctan2(y, x))
        assert np.abs(sim.path.wrap_difference(sim.s_proj - s_true)).max() < 1e-5
        lateral = radius - np.hypot(x, y)  # to the left of a counter-clockwise circle
        np.testing.assert_allclose(out.metrics[..., 1], np.abs(lateral - sim.q), atol=1e-6)


def test_tracked_projection_is_the_closest_point_of_the_paper_path():
    for sim, _ in closed_loop_poses(make_config(max_tracking_error=5.0)):
        grid = np.arange(0.0, sim.path.length, 2e-4)
        rows = sim.path.evaluate(grid)
        for b in range(2):
            for i in range(sim.n):
                d = np.hypot(rows[:, 0] - sim.pose[b, i, 0], rows[:, 1] - sim.pose[b, i, 1])
                k = int(np.argmin(d))
                assert abs(sim.path.wrap_difference(sim.s_proj[b, i] - grid[k])) < 2e-3
                at = sim.path.evaluate(sim.s_proj[b, i])
                assert np.hypot(*(sim.pose[b, i, :2] - at[:2])) == pytest.approx(d[k], abs=1e-6)


def test_projection_scans_where_newton_is_not_trusted():
    # a robot near the centre of a unit circle: 1 - kappa * lateral < 0.1, so the scan decides
    cfg = make_config(path=Circle(1.0), offsets=(0.0, 0.3, -0.3), max_tracking_error=5.0)
    sim = FormationSim(cfg)
    poses = np.array([[[0.03, 0.04, 0.0], [0.0, -0.7, 0.0], [0.9, 0.5, 1.0]]])
    s0 = np.array([[0.2, 4.0, 0.5]])
    sim.reset_arrays(poses, s0)
    for i in range(3):
        angle = np.arctan2(poses[0, i, 1], poses[0, i, 0])  # the closest point of the circle (s = angle)
        expected = sim.path.wrap(angle)
        assert abs(sim.path.wrap_difference(sim.s_proj[0, i] - expected)) < 0.02, i


def one_robot_on(path):
    """The config of one robot on ``path``, never terminated (the robots here start far off)."""
    return make_config(path=path, n_robots=1, offsets=(0.0,), edges=(), max_tracking_error=100.0)


def starts_near_the_crossing(path, rng, k, reach):
    """``k`` virtual vehicles within 1.5 m of arc of a figure eight's crossing (``s = 0`` or ``L / 2``), their
    robots uniform in discs of radius ``reach`` [m] about the reference points: ``s`` (k, 1), poses (k, 1, 3)."""
    s0 = path.wrap(rng.choice([0.0, path.length / 2], k) + rng.uniform(-1.5, 1.5, k))
    ref = path.evaluate(s0)
    r, a = reach * np.sqrt(rng.uniform(0.0, 1.0, k)), rng.uniform(-np.pi, np.pi, k)
    poses = np.stack([ref[:, 0] + r * np.cos(a), ref[:, 1] + r * np.sin(a), rng.uniform(-np.pi, np.pi, k)], axis=-1)
    return s0[:, None], poses[:, None]


def nearest_within(path, xy, centre, half):
    """The arc length of the point of the path nearest ``xy`` within ``half`` [m] of arc of ``centre``, by brute
    force (a 1 mm grid, then a 1 um one about its best), and whether it lies at an end of that stretch."""
    grid = centre + np.arange(-half, half + 5e-4, 1e-3)
    rows = path.evaluate(grid)
    k = int(np.argmin(np.hypot(rows[:, 0] - xy[0], rows[:, 1] - xy[1])))
    fine = grid[k] + np.arange(-1e-3, 1e-3, 1e-6)
    rows = path.evaluate(fine)
    best = fine[np.argmin(np.hypot(rows[:, 0] - xy[0], rows[:, 1] - xy[1]))]
    return float(path.wrap(best)), abs(best - centre) > half - 1e-2


def test_a_reset_projection_stays_inside_its_window():
    # a reset searches RESET_WINDOW of arc about the robot's virtual vehicle, its own branch; the Newton
    # step after the scan went on beyond it: a robot 2.3 m from its reference at the crossing (s = 0),
    # nearer a lobe's tip than to the window, was projected onto the tip, s = L / 4 = 4.197 m
    path = make_path("figure8")
    sim = FormationSim(one_robot_on(path))
    sim.reset_arrays(np.array([[[2.3, 0.0, 0.0]]]), np.array([[0.0]]))
    assert abs(path.wrap_difference(sim.s_proj[0, 0])) <= RESET_WINDOW
    k = 500
    sim = FormationSim(one_robot_on(path), batch=k)
    s0, poses = starts_near_the_crossing(path, np.random.default_rng(20), k, reach=2.5)
    sim.reset_arrays(poses, s0)
    assert np.abs(path.wrap_difference(sim.s_proj - s0)).max() <= RESET_WINDOW + 1e-9


def test_tracked_projection_reacquires_the_robot_branch_near_a_crossing():
    # robots start up to 1.5 m from their references near a figure eight's crossing and drive straight onto
    # the nearest point of their own branch (the path within RESET_WINDOW of the virtual vehicle, which
    # stays still), along its normal: it stays their nearest point. Tracking a local closest point dragged
    # the projection along a lobe, onto the other branch of the crossing, for good: after the first few
    # steps it must be that nearest point (to 2 mm of arc, the distance to 1e-6 m: the tracked point solves
    # (p - c(s)) . t(s) = 0 with the blended tangent, the brute force measures the distance to the table)
    path = make_path("figure8")
    k = 600
    sim = FormationSim(one_robot_on(path), batch=k)
    s0, poses = starts_near_the_crossing(path, np.random.default_rng(7), k, reach=1.5)
    nearest = [nearest_within(path, poses[b, 0, :2], s0[b, 0], RESET_WINDOW) for b in range(k)]
    s_true = np.array([s for s, _ in nearest])
    inside = ~np.array([end for _, end in nearest])  # the stretch holds the nearest point of the branch
    target = path.evaluate(s_true)[:, :2]
    about = path.evaluate(s_true[:, None] + np.arange(-3e-3, 3e-3, 1e-5))[..., :2]  # (k, 600, 2)
    out = sim.reset_arrays(poses, s0)
    speed = 1.0  # [m/s]: 0.12 m a step
    for step in range(20):
        way = target - sim.pose[:, 0, :2]
        dist = np.hypot(way[:, 0], way[:, 1])
        v = way * (np.minimum(speed, dist / sim.config.dt) / np.maximum(dist, 1e-12))[:, None]
        c, s = np.cos(sim.pose[:, 0, 2]), np.sin(sim.pose[:, 0, 2])
        twist = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], np.zeros(k)], axis=-1)  # body frame
        wheels = sim.geometry.wheels_from_twist(twist) / sim.config.wheel_speed_limit
        out = sim.step(np.concatenate([wheels, -np.ones((k, 1))], axis=-1)[:, None])  # the vehicle at rest
        if step < 2:
            continue
        xy = sim.pose[:, 0, :2]
        d_true = np.hypot(*(about - xy[:, None]).transpose(2, 0, 1)).min(axis=1)
        d_tracked = np.hypot(*(sim.state_arrays.proj_frame[:, 0, :2] - xy).T)
        wrong = inside & (
            (np.abs(path.wrap_difference(sim.s_proj[:, 0] - s_true)) > 2e-3) | (np.abs(d_tracked - d_true) > 1e-6)
        )
        assert not wrong.any(), (step, np.flatnonzero(wrong))
    assert inside.sum() > 0.9 * k
    np.testing.assert_allclose(out.metrics[inside, 0, CROSS_TRACK_ERROR], 0.0, atol=1e-6)  # on the path
