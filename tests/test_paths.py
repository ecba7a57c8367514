"""Analytic checks of the arc-length paths: length, curvature, heading, projection, clearance."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import formation_env
from formation_env.core.model import reference_paths
from formation_env.core.model.path_tables import CLEARANCE_CAP, REACQUIRE_MARGIN, RESET_WINDOW
from formation_env.core.model.reference_paths import Circle, Ellipse, FigureEight, Line, Waypoints, make_path


def test_formation_env_paths_is_a_module_and_an_attribute():
    """``from formation_env.paths import Ellipse`` imports (a real module), and ``formation_env.paths.Ellipse`` reads."""
    from formation_env import paths
    from formation_env.paths import Circle as PublicCircle
    from formation_env.paths import Ellipse as PublicEllipse

    assert formation_env.paths is paths and paths.__name__ == "formation_env.paths"
    assert PublicEllipse is formation_env.paths.Ellipse is Ellipse and PublicCircle is Circle
    assert set(paths.__all__) == set(reference_paths.__all__)  # every public name of the core's paths, no more
    assert all(getattr(paths, name) is getattr(reference_paths, name) for name in paths.__all__)
    assert isinstance(formation_env.make_config(path=paths.Ellipse(2.0, 1.0)).resolved_path, paths.Path)


def test_circle_is_exact():
    c = Circle(2.0, center=(1.0, -1.0))
    assert c.length == pytest.approx(4 * np.pi, rel=1e-9)
    s = np.linspace(0, c.length, 37)[:-1]
    row = c.evaluate(s)
    np.testing.assert_allclose(row[:, 3], 0.5, atol=1e-9)  # kappa = 1 / R
    ang = s / 2.0
    np.testing.assert_allclose(row[:, 0], 1.0 + 2.0 * np.cos(ang), atol=1e-6)
    np.testing.assert_allclose(row[:, 1], -1.0 + 2.0 * np.sin(ang), atol=1e-6)
    np.testing.assert_allclose(np.mod(row[:, 2] - ang - np.pi / 2 + np.pi, 2 * np.pi) - np.pi, 0.0, atol=1e-6)


def test_paper_ellipse_length_and_curvature_extremes():
    e = make_path("ellipse")
    a, b = 1.5, 1.0
    h = ((a - b) / (a + b)) ** 2
    ramanujan = np.pi * (a + b) * (1 + 3 * h / (10 + np.sqrt(4 - 3 * h)))  # error ~1e-11 for this ratio
    assert e.length == pytest.approx(ramanujan, rel=1e-8)
    assert e.max_curvature == pytest.approx(a / b**2, rel=1e-6)  # at the ends of the major axis
    assert e.min_curvature == pytest.approx(b / a**2, rel=1e-5)
    start = e.evaluate(0.0)
    rot = np.pi / 6
    np.testing.assert_allclose(start[:2], [1.5 * np.cos(rot), 1.5 * np.sin(rot)], atol=1e-9)
    assert start[2] == pytest.approx(rot + np.pi / 2)  # counter-clockwise


def test_line_clamps_and_closed_paths_wrap():
    line = Line(10.0, start=(1.0, 2.0), heading=np.pi / 2)
    np.testing.assert_allclose(line.evaluate(np.array([-1.0, 4.0, 12.0]))[:, :2], [[1, 2], [1, 6], [1, 12]], atol=1e-9)
    assert not line.closed
    e = Ellipse(1.5, 1.0)
    np.testing.assert_allclose(e.evaluate(e.length + 0.3)[:2], e.evaluate(0.3)[:2], atol=1e-9)
    assert e.wrap_difference(e.length - 0.1) == pytest.approx(-0.1)


def test_waypoints_pass_through_points_and_close_smoothly():
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 3.0], [0.0, 3.0]])
    w = Waypoints(pts, closed=True)
    for p in pts:
        s = w.project(p)
        np.testing.assert_allclose(w.position(s), p, atol=1e-4)
    # periodic spline: position and tangent continuous across s = 0
    np.testing.assert_allclose(w.evaluate(1e-6)[:2], w.evaluate(w.length - 1e-6)[:2], atol=1e-5)
    turn = w.evaluate(w.length - 1e-6)[2] - w.evaluate(1e-6)[2]
    assert np.mod(turn + np.pi, 2 * np.pi) - np.pi == pytest.approx(0, abs=1e-3)
    assert turn == pytest.approx(2 * np.pi, abs=1e-3)  # one full counter-clockwise turn
    open_path = Waypoints(pts, closed=False)
    assert not open_path.closed and open_path.length < w.length


def test_figure_eight_curvature_changes_sign():
    f = FigureEight()
    assert f.min_curvature < 0 < f.max_curvature


@settings(max_examples=60, deadline=None)
@given(s=st.floats(0.0, 7.9), d=st.floats(-0.3, 0.3))
def test_projection_recovers_arc_length(s, d):
    e = make_path("ellipse")
    row = e.evaluate(s)
    p = row[:2] + d * np.array([-np.sin(row[2]), np.cos(row[2])])  # d along the left normal
    s_hat = e.project(p)
    assert abs(e.wrap_difference(s_hat - s)) < 1e-4
    along, lateral = e.frenet(s_hat, p)
    assert abs(along) < 1e-4 and lateral == pytest.approx(d, abs=1e-4)


@pytest.mark.parametrize(
    "path",
    [
        make_path("figure8"),
        make_path("ellipse"),
        Circle(0.3),
        Line(20.0),
        Waypoints([[0, 0], [3, 0], [3, 2], [-1, -1], [0, 2]], closed=True),  # crosses itself
    ],
    ids=["figure8", "ellipse", "small-circle", "line", "waypoints"],
)
def test_clearance_bounds_where_another_point_of_the_path_is_nearer(path):
    # the tracking searches for a nearer point of the path only where a robot is farther from its
    # projection than the clearance of the path there (formation_env.core.kernels.physics.project): within it, no
    # point within 2 RESET_WINDOW of arc length may be nearer to the robot by REACQUIRE_MARGIN
    t = path.tables
    count = len(t.search_idx)
    rng = np.random.default_rng(3)
    s = rng.uniform(0.0, path.length, 300)
    k = np.rint(s / (t.search_idx[1] * t.h)).astype(int)
    k = k % count if path.closed else np.minimum(k, count - 1)
    side = rng.integers(0, 2, 300)
    offset = t.clearance[side, k] * rng.uniform(0.5, 1.0, 300)
    row = path.evaluate(s)
    left = np.stack([-np.sin(row[:, 2]), np.cos(row[:, 2])], axis=-1)
    robot = row[:, :2] + np.where(side == 0, offset, -offset)[:, None] * left
    grid = np.arange(0.0, path.length, 1e-3)
    points = path.evaluate(grid)
    for j in range(300):
        near = np.abs(path.wrap_difference(grid - s[j])) <= 2 * RESET_WINDOW
        d = np.hypot(points[near, 0] - robot[j, 0], points[near, 1] - robot[j, 1]).min()
        assert d > offset[j] - REACQUIRE_MARGIN, (s[j], side[j], offset[j], d)
    np.testing.assert_array_equal(t.clearance_floor, t.clearance.min(axis=1))


def test_clearance_of_a_circle_is_its_radius():
    # inside a circle the far side comes nearer than the projection once past the centre; outside, never
    t = Circle(1.0).tables
    assert np.all((t.clearance[0] > 1.0) & (t.clearance[0] < 1.0 + REACQUIRE_MARGIN / 2))
    np.testing.assert_array_equal(t.clearance[1], CLEARANCE_CAP)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda: Ellipse(-1.0, 1.0), "semi-axes"),
        (lambda: Circle(0.0), "radius"),
        (lambda: Line(-2.0), "length"),
        (lambda: Waypoints([[0, 0]]), "at least 2"),
        (lambda: Waypoints([[0, 0], [0, 0], [1, 1]]), "distinct"),
        (lambda: Waypoints(np.zeros((3, 3))), r"shaped \(k, 2\)"),
        (lambda: make_path("spiral"), "expected one of"),
    ],
)
def test_bad_paths_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()
