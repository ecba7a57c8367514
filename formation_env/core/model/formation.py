"""Flexible formation along one path (paper Sec. II-A): graph algebra and reference motion.

A robot's coordinates are ``[s_i, q_i]``: arc length of its virtual vehicle on the reference
path and a constant lateral offset (positive to the left of the direction of travel). Desired
along-path spacings ``p_ij`` live on the edges of an undirected, connected graph, with
``s_j = s_i + p_ij`` in formation and ``p_ji = -p_ij``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from formation_env.core.model.reference_paths import Path
from formation_env.core.model.validators import edge_triples, integer

FloatArray = NDArray[np.float64]

__all__ = ["FormationGraph", "reference_velocities", "check_offsets"]


@dataclass(frozen=True)
class FormationGraph:
    """Undirected formation graph with desired spacings on its edges.

    Args:
        n: number of robots.
        edges: ``(i, j, p_ij)`` triples, 0-based robot indices, ``p_ij`` in metres.
    """

    n: int
    edges: tuple[tuple[int, int, float], ...]
    incidence: FloatArray = field(init=False, repr=False)  # (N, M): +1 at i, -1 at j
    neighbours: tuple[tuple[int, ...], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, edges = self.n, self.edges
        n = integer("n_robots", n, 1)
        edges = edge_triples("edges", edges)  # integer indices (a float index is refused, not truncated)
        object.__setattr__(self, "n", n)
        if n > 1 and not edges:
            raise ValueError(f"edges: {n} robots need at least {n - 1} edges to be connected")
        seen = set()
        for i, j, p in edges:
            if not (0 <= i < n and 0 <= j < n):
                raise ValueError(f"edges: edge ({i}, {j}) names a robot outside 0..{n - 1}")
            if i == j:
                raise ValueError(f"edges: self-loop ({i}, {j}) is not allowed")
            if frozenset((i, j)) in seen:
                raise ValueError(f"edges: edge ({i}, {j}) is given twice")
            if not np.isfinite(p):
                raise ValueError(f"edges: spacing of edge ({i}, {j}) must be finite, got {p}")
            seen.add(frozenset((i, j)))
        inc = np.zeros((n, len(edges)))
        for m, (i, j, _) in enumerate(edges):
            inc[i, m], inc[j, m] = 1.0, -1.0
        nbrs: list[list[int]] = [[] for _ in range(n)]
        for i, j, _ in edges:
            nbrs[i].append(j)
            nbrs[j].append(i)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "incidence", inc)
        object.__setattr__(self, "neighbours", tuple(tuple(sorted(v)) for v in nbrs))
        if n > 1 and np.sum(np.linalg.eigvalsh(self.laplacian()) < 1e-9) > 1:
            raise ValueError(f"edges: the formation graph {[e[:2] for e in edges]} is not connected")
        # consistency: p must be realisable, p = -C^T s^c for some s^c (sums around cycles vanish)
        if edges:
            residual = self.spacing_vector + self.incidence.T @ self.formation_positions()
            if np.max(np.abs(residual)) > 1e-6:
                raise ValueError(
                    "edges: spacings p_ij are inconsistent around a cycle of the graph "
                    f"(no positions satisfy s_j = s_i + p_ij; residual {np.max(np.abs(residual)):.3g} m)"
                )

    @property
    def spacing_vector(self) -> FloatArray:
        """``p`` of ``E = C^T s + p``, shaped ``(M,)``."""
        return np.array([p for _, _, p in self.edges])

    @property
    def max_degree(self) -> int:
        return max((len(v) for v in self.neighbours), default=0)

    def laplacian(self, weight: float = 1.0) -> FloatArray:
        """Weighted Laplacian ``W_Sigma = W C C^T`` (paper Sec. III), shaped ``(N, N)``."""
        return weight * self.incidence @ self.incidence.T

    def formation_positions(self) -> FloatArray:
        """Arc lengths ``s^c`` that satisfy every spacing, with ``s^c_0 = 0``, shaped ``(N,)``."""
        if not self.edges:
            return np.zeros(self.n)
        sol, *_ = np.linalg.lstsq(self.incidence.T, -self.spacing_vector, rcond=None)
        return sol - sol[0]

    def formation_errors(self, s: FloatArray, path: Path | None = None) -> FloatArray:
        """Edge errors ``E = C^T s + p``, i.e. ``e_ij = s_i - s_j + p_ij``.

        Args:
            s: ``(..., N)`` arc lengths.
            path: if given and closed, errors are wrapped to the shortest way around the loop.

        Returns:
            ``(..., M)`` errors [m].
        """
        e = np.asarray(s) @ self.incidence + self.spacing_vector
        return path.wrap_difference(e) if path is not None else e

    def neighbour_table(self, width: int | None = None) -> tuple[NDArray[np.intp], FloatArray, FloatArray]:
        """Padded neighbour lists for vectorised code.

        Args:
            width: slots ``D`` per robot, at least the maximum degree; None: the maximum degree (at least 1).

        Returns:
            ``(index, mask, spacing)`` each shaped ``(N, D)``:
            neighbour index (self where padded), 1/0 mask, and ``p_ij`` oriented from the robot
            to the neighbour.
        """
        d = max(self.max_degree, 1) if width is None else integer("width", width, max(self.max_degree, 1))
        idx = np.tile(np.arange(self.n)[:, None], (1, d))
        mask = np.zeros((self.n, d))
        spacing = np.zeros((self.n, d))
        p = {}
        for i, j, pij in self.edges:
            p[(i, j)], p[(j, i)] = pij, -pij
        for i, nb in enumerate(self.neighbours):
            for k, j in enumerate(nb):
                idx[i, k], mask[i, k], spacing[i, k] = j, 1.0, p[(i, j)]
        return idx, mask, spacing


def reference_velocities(kappa_p: FloatArray, q: FloatArray, u_o: float) -> tuple[FloatArray, FloatArray]:
    """Eq. (2)-(3): desired forward and angular speed of a robot at offset ``q``.

    Outer robots (``q kappa_p < 0``) get ``u_r > u_o``, inner ones ``u_r < u_o``.

    Returns:
        ``(u_r, omega_r)`` [m/s, rad/s].
    """
    scale = 1.0 - kappa_p * q
    u_r = u_o * scale
    return u_r, kappa_p / scale * u_r  # omega_r = k(l) u_r = k_p u_o


def check_offsets(path: Path, offsets: Sequence[float]) -> None:
    """Raise if any offset reaches a centre of curvature (``1 - q k_p(s) <= 0``), where eq. (1)-(4) fail."""
    for i, q in enumerate(offsets):
        worst = q * (path.max_curvature if q > 0 else path.min_curvature)
        if 1.0 - worst <= 1e-3:
            raise ValueError(
                f"offsets: q_{i} = {q} m reaches the centre of curvature of the path "
                f"(1 - q k_p(s) = {1.0 - worst:.3g} <= 0 somewhere; |q| must stay below the radius of curvature)"
            )
