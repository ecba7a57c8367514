"""A path's arc-length tables and their compiled look-ups (position, tangent, curvature, projection).

:class:`PathTables` is built once by :class:`formation_env.core.paths.Path`; the kernels here read
it inside compiled code. Entry points called from Python (``evaluate_many``, ``project_many``) take
the tables unpacked (``*tables``) and rebuild the named tuple inside: numba types a tuple argument
field by field on every call, which costs microseconds, while plain arrays and scalars are typed in
nanoseconds.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from formation_env.core._jit import helper, inline, kernel
from formation_env.core.arith import modulo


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
    search_cs: np.ndarray  # (2, m): cos and sin of their tangent angles (for the Newton step)
    block_xy: np.ndarray  # (2, ceil(m / SEARCH_BLOCK)): centres of runs of SEARCH_BLOCK search samples
    block_r: np.ndarray  # (ceil(m / SEARCH_BLOCK),): radius of each run about its centre [m]
    tangent: np.ndarray  # (n + 1, 2): cos and sin of theta at s = k h (for the tracking Newton steps)
    tangent_delta: np.ndarray  # (n, 2): tangent[k + 1] - tangent[k]


SEARCH_BLOCK = 8  # search samples per block of the scan's bounds
_BOUND_MARGIN = 1e-9  # [m] slack of the bounds, far above their rounding (~1e-15 m)
NEWTON_TOL = 1e-4  # [m] a tracking Newton step this short is the last (what is left is ~kappa * 1e-8 m)
NEWTON_STEPS = 6  # tracking Newton steps before the scan takes over (2-3 are typical)
_MIN_DENOMINATOR = 0.1  # 1 - kappa * lateral below this: near the centre of curvature, Newton is not trusted


def search_tables(table: np.ndarray, search_idx: np.ndarray) -> tuple[np.ndarray, ...]:
    """The fields of :class:`PathTables` from ``search_xy`` on, for the rows ``search_idx`` of ``table``."""
    xy = table[search_idx, :2].T.copy()  # (2, m)
    # math.cos is the C library's, which compiled np.cos calls too: the same numbers, bit for bit, as
    # computing them in the kernel
    cs = np.array([[math.cos(t) for t in table[search_idx, 2]], [math.sin(t) for t in table[search_idx, 2]]])
    starts = range(0, xy.shape[1], SEARCH_BLOCK)
    centres = np.array([xy[:, j : j + SEARCH_BLOCK].mean(axis=1) for j in starts]).T.copy()
    radii = np.array([np.hypot(*(xy[:, j : j + SEARCH_BLOCK] - centres[:, [k]])).max() for k, j in enumerate(starts)])
    tangent = np.stack([np.cos(table[:, 2]), np.sin(table[:, 2])], axis=-1)
    return xy, cs, centres, radii, tangent, np.diff(tangent, axis=0)


@helper
def wrap_s(length: float, closed: bool, s: float) -> float:
    """Arc length onto the path: modulo ``length`` if closed, clamped if open."""
    if closed:
        return modulo(s, length)  # bit for bit s % length, without its fmod call in a step
    return min(max(s, 0.0), length)


@helper
def wrap_ds(length: float, closed: bool, ds: float) -> float:
    """Shortest signed arc-length difference on a closed path (unchanged on an open one)."""
    if closed:
        return modulo(ds + 0.5 * length, length) - 0.5 * length
    return ds


@helper
def row(path: PathTables, s: float) -> tuple[int, float]:
    """The table interval ``i`` holding arc length ``s`` and the fraction ``f`` of the way through it."""
    u = wrap_s(path.length, path.closed, s) / path.h
    i = min(int(u), path.n - 1)
    return i, u - i


@helper
def lookup(path: PathTables, s: float) -> tuple[float, float, float, float]:
    """``(x, y, theta, kappa)`` at arc length ``s``: linear blend of the arc-length table."""
    i, f = row(path, s)
    t, d = path.table, path.delta
    return t[i, 0] + f * d[i, 0], t[i, 1] + f * d[i, 1], t[i, 2] + f * d[i, 2], t[i, 3] + f * d[i, 3]


@helper
def frame(path: PathTables, s: float) -> tuple[float, float, float, float, float, float]:
    """``(x, y, theta, kappa, cos theta, sin theta)`` at ``s``: :func:`lookup` and the blended tangent.

    The tangent is the blend of the table's cosines and sines, not ``cos`` and ``sin`` of the blended
    angle: no trigonometry, and unit to ``kappa^2 h^2 / 8`` (~1e-6 at ``h`` = 2 mm, ``kappa`` = 2).
    """
    i, f = row(path, s)
    t, d, tc, td = path.table, path.delta, path.tangent, path.tangent_delta
    return (
        t[i, 0] + f * d[i, 0],
        t[i, 1] + f * d[i, 1],
        t[i, 2] + f * d[i, 2],
        t[i, 3] + f * d[i, 3],
        tc[i, 0] + f * td[i, 0],
        tc[i, 1] + f * td[i, 1],
    )


@inline
def track(path: PathTables, px: float, py: float, s: float, at_s: tuple, reach: float):
    """The point of the path closest to ``(px, py)`` near ``s``: Newton's method on ``(p - c(s)) . t(s) = 0``.

    ``at_s`` is :func:`frame` at ``s`` (a tracker keeps it from its last call, so that the first
    step reads no table). Tracking a previous projection this way takes 1-3 steps, each reading the
    table once, where a scan reads dozens of samples; the frame returned is the table's, or is
    carried from it along the last step (below ``NEWTON_TOL``) to first order. Gives up (``False``) near a centre of curvature, where the distance is
    not convex, if the root is farther than ``reach`` [m] of arc length from ``s``, or after
    ``NEWTON_STEPS`` steps; :func:`closest` scans then.

    Returns:
        ``(s, converged, frame at s)``.
    """
    fr = at_s
    read = False  # fr read from the table in this call
    moved = 0.0
    for _ in range(NEWTON_STEPS):
        x, y, theta, kappa, c, sn = fr
        ex = px - x
        ey = py - y
        denominator = 1.0 - kappa * (-ex * sn + ey * c)
        if denominator < _MIN_DENOMINATOR:
            return s, False, fr
        step = (ex * c + ey * sn) / denominator
        moved += step
        if abs(moved) > reach:
            return s, False, fr
        after = wrap_s(path.length, path.closed, s + step)
        if after == s:  # converged to the last bit, or held at the end of an open path
            return s, True, fr
        if abs(step) < NEWTON_TOL:
            if not read:  # at_s may itself be carried along: read the table, so that errors never add up
                return after, True, frame(path, after)
            # the last step, short enough to carry the frame along it to first order (an error of
            # ~kappa step^2 / 2 < 1e-8 m) instead of reading the table once more
            d = after - s if not path.closed else step
            turn = d * kappa
            return after, True, (x + d * c, y + d * sn, theta + turn, kappa, c - turn * sn, sn + turn * c)
        s = after
        fr = frame(path, s)
        read = True
    return s, False, fr


@helper
def _scan(path: PathTables, px: float, py: float, lo: int, hi: int, best: float, k: int, bound: float):
    """The nearest of the search samples ``lo <= m < hi`` to ``(px, py)`` if nearer than ``best``.

    ``best`` is a squared distance and ``k`` its sample; ``bound`` [m] exceeds the distance of some
    sample of the search. A block of samples whose bounding circle lies farther than ``bound`` is
    skipped: each of its samples is strictly farther than the nearest sample, so the result is that
    of scanning every sample, bit for bit, while a tracking scan reads ~2 of its ~13 blocks.

    Returns:
        ``(d^2, m, bound)``: the nearest so far, its index into the search samples, the bound tightened.
    """
    xy, centre, radius = path.search_xy, path.block_xy, path.block_r
    for j in range(lo // SEARCH_BLOCK, (hi + SEARCH_BLOCK - 1) // SEARCH_BLOCK):
        ex = px - centre[0, j]
        ey = py - centre[1, j]
        reach = radius[j] + bound
        if ex * ex + ey * ey > reach * reach:
            continue
        for m in range(max(lo, j * SEARCH_BLOCK), min(hi, (j + 1) * SEARCH_BLOCK)):
            dx = px - xy[0, m]
            dy = py - xy[1, m]
            d = dx * dx + dy * dy
            if d < best:
                best = d
                k = m
        bound = min(bound, np.sqrt(best) + _BOUND_MARGIN)
    return best, k, bound


@helper
def closest(path: PathTables, px: float, py: float, s_prev: float = 0.0, window: float = -1.0) -> float:
    """Arc length of the point of the path closest to ``(px, py)``: scan, then one Newton step (global searches).

    With ``window > 0`` only samples within ``window`` [m] of arc length of ``s_prev`` are scanned
    (tracking a previous projection, which keeps it continuous where a path crosses itself);
    otherwise the whole path is. When tracking, the distance of the sample at ``s_prev`` bounds the
    scan from its start (see :func:`_scan`).
    """
    table = path.table
    count = path.search_idx.shape[0]
    spacing = path.search_idx[1] * path.h if count > 1 else path.length
    bound = np.inf
    if window > 0.0:
        half = int(window / spacing) + 1
        centre = int(round(s_prev / spacing))
        first, last = centre - half, centre + half + 1
        c = centre % count if path.closed else min(max(centre, max(first, 0)), min(last, count) - 1)
        bound = np.sqrt((px - path.search_xy[0, c]) ** 2 + (py - path.search_xy[1, c]) ** 2) + _BOUND_MARGIN
    else:
        first, last = 0, count
    best = np.inf
    m = 0
    if not path.closed:
        best, m, bound = _scan(path, px, py, max(first, 0), min(last, count), best, m, bound)
    elif -count <= first and last <= 2 * count:
        # the window in up to three contiguous runs, in the order of m (no modulo per sample: the scan
        # is most of a step's cost)
        best, m, bound = _scan(path, px, py, first + count, min(count, last + count), best, m, bound)
        best, m, bound = _scan(path, px, py, max(first, 0), min(last, count), best, m, bound)
        best, m, bound = _scan(path, px, py, max(first - count, 0), last - count, best, m, bound)
    else:  # a window longer than the path: sample by sample, modulo the count
        for j in range(first, last):
            best, m, _ = _scan(path, px, py, j % count, j % count + 1, best, m, np.inf)
    k = path.search_idx[m]
    ex = px - table[k, 0]
    ey = py - table[k, 1]
    c = path.search_cs[0, m]
    sn = path.search_cs[1, m]
    along = ex * c + ey * sn
    lateral = -ex * sn + ey * c
    step = along / max(1.0 - table[k, 3] * lateral, 0.1)  # Newton step on (p - c(s)) . t(s) = 0
    return wrap_s(path.length, path.closed, k * path.h + step)


@kernel
def evaluate_many(s: np.ndarray, out: np.ndarray, *tables) -> None:
    """``out[k] = lookup(s[k])`` for ``s`` shaped ``(K,)``, ``out`` ``(K, 4)``."""
    path = PathTables(*tables)
    for k in range(s.shape[0]):
        x, y, th, kap = lookup(path, s[k])
        out[k, 0] = x
        out[k, 1] = y
        out[k, 2] = th
        out[k, 3] = kap


@kernel
def project_many(xy: np.ndarray, out: np.ndarray, *tables) -> None:
    """``out[k] = closest(xy[k])`` (a global search) for ``xy`` shaped ``(K, 2)``."""
    path = PathTables(*tables)
    for k in range(xy.shape[0]):
        out[k] = closest(path, xy[k, 0], xy[k, 1])
