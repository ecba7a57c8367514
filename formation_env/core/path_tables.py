"""A path's arc-length tables and their compiled look-ups (position, tangent, curvature, projection).

:class:`PathTables` is built once by :class:`formation_env.core.paths.Path`; the kernels here read
it inside compiled code. Entry points called from Python (``evaluate_many``, ``project_many``) take
the tables unpacked (``*tables``) and rebuild the named tuple inside: numba types a tuple argument
field by field on every call, which costs microseconds, while plain arrays and scalars are typed in
nanoseconds.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from formation_env.core._jit import inline, jit


class PathTables(NamedTuple):
    """A path resampled uniformly in arc length (see :meth:`formation_env.core.paths.Path._build`)."""

    table: np.ndarray  # (n + 1, 4): x, y [m], theta (unwrapped) [rad], kappa [1/m] at s = k h
    delta: np.ndarray  # (n, 4): table[k + 1] - table[k], for the linear blend
    h: float  # [m] arc-length spacing of the table
    n: int  # number of intervals
    length: float  # [m] total arc length L
    closed: bool  # s wraps modulo L if closed, clamps to [0, L] if open
    search_idx: np.ndarray  # (m,): table rows scanned by the closest-point search
    search_xy: np.ndarray  # (2, m): their positions


@inline
def wrap_s(length: float, closed: bool, s: float) -> float:
    """Arc length onto the path: modulo ``length`` if closed, clamped if open."""
    if closed:
        if 0.0 < s < length:  # bit for bit the modulo, without its fmod call (~10 ns) in the common case
            return s
        return s % length
    return min(max(s, 0.0), length)


@inline
def wrap_ds(length: float, closed: bool, ds: float) -> float:
    """Shortest signed arc-length difference on a closed path (unchanged on an open one)."""
    if closed:
        x = ds + 0.5 * length
        if 0.0 < x < length:  # bit for bit the modulo, without its fmod call in the common case
            return x - 0.5 * length
        return x % length - 0.5 * length
    return ds


@inline
def lookup(path: PathTables, s: float) -> tuple[float, float, float, float]:
    """``(x, y, theta, kappa)`` at arc length ``s``: linear blend of the arc-length table."""
    u = wrap_s(path.length, path.closed, s) / path.h
    i = min(int(u), path.n - 1)
    f = u - i
    t, d = path.table, path.delta
    return t[i, 0] + f * d[i, 0], t[i, 1] + f * d[i, 1], t[i, 2] + f * d[i, 2], t[i, 3] + f * d[i, 3]


@inline
def _scan(
    search_idx: np.ndarray, search_xy: np.ndarray, px: float, py: float, lo: int, hi: int, best: float, k: int
) -> tuple[float, int]:
    """The nearest of the search samples ``lo <= m < hi`` to ``(px, py)`` if nearer than ``best``: ``(d^2, row)``."""
    for m in range(lo, hi):
        dx = px - search_xy[0, m]
        dy = py - search_xy[1, m]
        d = dx * dx + dy * dy
        if d < best:
            best = d
            k = search_idx[m]
    return best, k


@inline
def closest(path: PathTables, px: float, py: float, s_prev: float = 0.0, window: float = -1.0) -> float:
    """Arc length of the point of the path closest to ``(px, py)``: scan, then one Newton step.

    With ``window > 0`` only samples within ``window`` [m] of arc length of ``s_prev`` are scanned
    (tracking a previous projection, which keeps it continuous where a path crosses itself);
    otherwise the whole path is.
    """
    search_idx, search_xy, table = path.search_idx, path.search_xy, path.table
    count = search_idx.shape[0]
    spacing = search_idx[1] * path.h if count > 1 else path.length
    if window > 0.0:
        half = int(window / spacing) + 1
        centre = int(round(s_prev / spacing))
        first, last = centre - half, centre + half + 1
    else:
        first, last = 0, count
    best = np.inf
    k = 0
    if not path.closed:
        best, k = _scan(search_idx, search_xy, px, py, max(first, 0), min(last, count), best, k)
    elif -count <= first and last <= 2 * count:
        # the window in up to three contiguous runs, in the order of m (no modulo per sample: the scan
        # is most of a step's cost)
        best, k = _scan(search_idx, search_xy, px, py, first + count, min(count, last + count), best, k)
        best, k = _scan(search_idx, search_xy, px, py, max(first, 0), min(last, count), best, k)
        best, k = _scan(search_idx, search_xy, px, py, max(first - count, 0), last - count, best, k)
    else:
        for m in range(first, last):
            best, k = _scan(search_idx, search_xy, px, py, m % count, m % count + 1, best, k)
    ex = px - table[k, 0]
    ey = py - table[k, 1]
    c = np.cos(table[k, 2])
    sn = np.sin(table[k, 2])
    along = ex * c + ey * sn
    lateral = -ex * sn + ey * c
    step = along / max(1.0 - table[k, 3] * lateral, 0.1)  # Newton step on (p - c(s)) . t(s) = 0
    return wrap_s(path.length, path.closed, k * path.h + step)


@jit
def evaluate_many(s: np.ndarray, out: np.ndarray, *tables) -> None:
    """``out[k] = lookup(s[k])`` for ``s`` shaped ``(K,)``, ``out`` ``(K, 4)``."""
    path = PathTables(*tables)
    for k in range(s.shape[0]):
        x, y, th, kap = lookup(path, s[k])
        out[k, 0] = x
        out[k, 1] = y
        out[k, 2] = th
        out[k, 3] = kap


@jit
def project_many(xy: np.ndarray, out: np.ndarray, *tables) -> None:
    """``out[k] = closest(xy[k])`` (a global search) for ``xy`` shaped ``(K, 2)``."""
    path = PathTables(*tables)
    for k in range(xy.shape[0]):
        out[k] = closest(path, xy[k, 0], xy[k, 1])
