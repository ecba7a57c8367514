"""Formation algebra: incidence, E = C^T s + p, the weighted Laplacian, reference motion, validation."""

import numpy as np
import pytest

from formation_env.core.model.formation import FormationGraph, check_offsets, reference_velocities
from formation_env.core.model.kinematics import reference_pose
from formation_env.core.model.reference_paths import Circle, make_path

PAPER = ((0, 1, -0.4), (1, 2, -0.4))


def test_formation_error_and_desired_positions():
    g = FormationGraph(3, PAPER)
    np.testing.assert_allclose(g.incidence, [[1, 0], [-1, 1], [0, -1]])
    sc = g.formation_positions()
    np.testing.assert_allclose(sc, [0.0, -0.4, -0.8])  # s_j = s_i + p_ij
    np.testing.assert_allclose(g.formation_errors(sc), 0.0, atol=1e-12)
    np.testing.assert_allclose(g.formation_errors(np.array([1.0, 0.7, 0.1])), [1.0 - 0.7 - 0.4, 0.7 - 0.1 - 0.4])


def test_formation_errors_wrap_on_a_closed_path():
    path = Circle(1.0)
    g = FormationGraph(2, ((0, 1, -0.4),))
    s = np.array([0.1, path.length - 0.3])  # robot 1 is 0.4 behind robot 0, across s = 0
    np.testing.assert_allclose(g.formation_errors(s, path), [0.0], atol=1e-12)


def test_laplacian_spectrum_of_a_chain():
    n = 5
    g = FormationGraph(n, tuple((i, i + 1, -0.3) for i in range(n - 1)))
    lam = np.linalg.eigvalsh(g.laplacian(0.05))
    assert lam[0] == pytest.approx(0.0, abs=1e-12)
    assert lam[1] == pytest.approx(0.05 * (2 - 2 * np.cos(np.pi / n)))  # lambda_2 of a path graph
    np.testing.assert_allclose(g.laplacian(), g.incidence @ g.incidence.T)


def test_neighbour_table_orients_spacings():
    idx, mask, p = FormationGraph(3, PAPER).neighbour_table()
    assert idx.shape == (3, 2)
    np.testing.assert_allclose(mask, [[1, 0], [1, 1], [1, 0]])
    assert p[0, 0] == -0.4 and p[1, 0] == 0.4 and p[1, 1] == -0.4  # p_10 = -p_01


@pytest.mark.parametrize(
    "n, edges, match",
    [
        (3, ((0, 1, -0.4),), "not connected"),
        (3, ((0, 1, -0.4), (1, 3, 0.1)), "outside"),
        (3, ((0, 1, -0.4), (1, 2, -0.4), (2, 0, 0.5)), "inconsistent"),
        (2, ((0, 1, 0.1), (1, 0, 0.2)), "twice"),
        (2, ((0, 0, 0.1),), "self-loop"),
        (2, (), "at least 1"),
        (2, ((0, 1),), "triples"),
    ],
)
def test_bad_graphs_are_refused(n, edges, match):
    with pytest.raises(ValueError, match=match):
        FormationGraph(n, edges)


def test_consistent_cycle_is_accepted():
    g = FormationGraph(3, ((0, 1, -0.4), (1, 2, -0.4), (2, 0, 0.8)))
    np.testing.assert_allclose(g.formation_errors(g.formation_positions()), 0.0, atol=1e-12)


def test_reference_pose_and_flexible_speeds():
    row = np.array([1.0, 2.0, np.pi / 2, 0.5])  # heading north: left is -x
    np.testing.assert_allclose(reference_pose(row, 0.4), [0.6, 2.0, np.pi / 2], atol=1e-12)  # eq. (1)
    u_r, w_r = reference_velocities(np.array([0.5, 0.5]), np.array([0.4, -0.4]), 0.4)  # eq. (2)
    np.testing.assert_allclose(u_r, [0.4 * 0.8, 0.4 * 1.2])  # inner slower, outer faster
    np.testing.assert_allclose(w_r, [0.2, 0.2])  # both turn with the path: k_p u_o


def test_offsets_through_the_centre_of_curvature_are_refused():
    path = make_path("ellipse")  # smallest radius of curvature b^2 / a = 0.667 m
    check_offsets(path, [0.6, -3.0])  # outside any centre of curvature: fine
    with pytest.raises(ValueError, match="offsets: q_0"):
        check_offsets(path, [0.7])
