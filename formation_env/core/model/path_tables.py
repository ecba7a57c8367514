"""A path's arc-length tables and their compiled look-ups (position, tangent, curvature, projection).

:class:`PathTables` is built once by :class:`formation_env.core.model.reference_paths.Path`; the kernels here read
it inside compiled code. Entry points called from Python (``evaluate_many``, ``project_many``) take
the tables unpacked (``*tables``) and rebuild the named tuple inside: numba types a tuple argument
field by field on every call, which costs microseconds, while plain arrays and scalars are typed in
nanoseconds.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from formation_env.core.model.arith import modulo
from formation_env.core.runtime.jit import helper, inline, kernel


class PathTables(NamedTuple):
    """A path resampled uniformly in arc length (see :meth:`formation_env.core.model.reference_paths.Path._build`)."""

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
    clearance: np.ndarray  # (2, m): offsets [m] left and right of each search sample (clearance_table)
    clearance_floor: np.ndarray  # (2,): the least clearance on each side [m]


SEARCH_BLOCK = 8  # search samples per block of the scan's bounds
_BOUND_MARGIN = 1e-9  # [m] slack of the bounds, far above their rounding (~1e-15 m)
NEWTON_TOL = 1e-4  # [m] a tracking Newton step this short is the last (what is left is ~kappa * 1e-8 m)
NEWTON_STEPS = 6  # tracking Newton steps before the scan takes over (2-3 are typical)
_MIN_DENOMINATOR = 0.1  # 1 - kappa * lateral below this: near the centre of curvature, Newton is not trusted
RESET_WINDOW = 3.0  # [m] arc length searched around the virtual vehicle at a reset (its robot starts near it)
REACQUIRE_MARGIN = 0.25  # [m] how much nearer another point must be for a tracked projection to jump to it
CLEARANCE_CAP = 3.0  # [m] clearances are stored up to this: a robot farther from its projection always checks
_CLEARANCE_CHUNK = 16  # search blocks whose samples' clearances are computed together (bounds the arrays built)


def search_tables(table: np.ndarray, search_idx: np.ndarray, h: float, closed: bool) -> tuple[np.ndarray, ...]:
    """The fields of :class:`PathTables` from ``search_xy`` on, for the rows ``search_idx`` of ``table``
    (spaced ``h`` [m] of arc length)."""
    xy = table[search_idx, :2].T.copy()  # (2, m)
    # math.cos is the C library's, which compiled np.cos calls too: the same numbers, bit for bit, as
    # computing them in the kernel
    cs = np.array([[math.cos(t) for t in table[search_idx, 2]], [math.sin(t) for t in table[search_idx, 2]]])
    starts = range(0, xy.shape[1], SEARCH_BLOCK)
    centres = np.array([xy[:, j : j + SEARCH_BLOCK].mean(axis=1) for j in starts]).T.copy()
    radii = np.array([np.hypot(*(xy[:, j : j + SEARCH_BLOCK] - centres[:, [k]])).max() for k, j in enumerate(starts)])
    tangent = np.stack([np.cos(table[:, 2]), np.sin(table[:, 2])], axis=-1)
    arc = search_idx * h
    clearance = clearance_table(xy, cs, centres, radii, arc, (table.shape[0] - 1) * h, closed)
    return xy, cs, centres, radii, tangent, np.diff(tangent, axis=0), clearance, clearance.min(axis=1)


def clearance_table(
    xy: np.ndarray, cs: np.ndarray, centres: np.ndarray, radii: np.ndarray, arc: np.ndarray, length: float, closed: bool
) -> np.ndarray:
    """``(2, m)``: for each search sample (at arc lengths ``arc``), the lateral offsets [m] to its left and its
    right beyond which a point of the path within ``2 RESET_WINDOW`` of arc length may be nearer than
    the offset less ``REACQUIRE_MARGIN`` (at most ``CLEARANCE_CAP``).

    A point ``p = c_k + l n_k`` at ``l > 0`` on the left normal of sample ``k`` is nearer than
    ``l - M'`` to the points inside the circle of centre ``p`` and radius ``l - M'``, which grows
    with ``l``. It meets a block of samples, the circle of centre ``(a, b)`` (in sample ``k``'s
    frame: along, left) and radius ``r``, from ``l = (a^2 + b^2 - rho^2) / (2 (b + rho))`` on,
    ``rho = r - M'``, and never where ``b + rho <= 0`` (the block lies behind the tangent). The
    clearance is the least of these over the blocks (the right side mirrors ``b``), a lower bound
    over their samples; ``M'`` is half the margin, the other half covering the spacing of the
    samples (a tracked point between samples, whose normal turns by ``kappa`` times the spacing, and
    the path between the samples): a robot within the clearance of its projection has no point of
    the path within that arc length nearer by the margin wherever ``|kappa l| < 10``.

    The arc length is what a re-acquisition searches, ``RESET_WINDOW`` about a virtual vehicle within
    ``RESET_WINDOW`` of the projection (:func:`formation_env.core.kernels.physics.project` searches whenever
    the projection is farther): the other branch of a figure eight's crossing, half a lap away,
    raises no search. The cost is in proportion to the path's length.
    """
    half = 0.5 * REACQUIRE_MARGIN
    m, count = xy.shape[1], centres.shape[1]
    spacing = arc[1] - arc[0] if m > 1 else length
    reach = 2.0 * RESET_WINDOW + spacing  # [m] from a sample, covering the projection's half a spacing from it
    lo, hi = arc[::SEARCH_BLOCK], arc[np.minimum(np.arange(0, m, SEARCH_BLOCK) + SEARCH_BLOCK - 1, m - 1)]
    out = np.full((2, m), CLEARANCE_CAP)
    for first in range(0, m, _CLEARANCE_CHUNK * SEARCH_BLOCK):
        rows = slice(first, min(first + _CLEARANCE_CHUNK * SEARCH_BLOCK, m))
        # the blocks whose samples may lie within reach of these: a run of indices, modulo the count on a loop
        below = int(np.floor((first * spacing - reach) / (SEARCH_BLOCK * spacing))) - 1
        above = int(np.ceil((rows.stop * spacing + reach) / (SEARCH_BLOCK * spacing))) + 1
        if not closed:
            near = np.arange(max(below, 0), min(above, count))
        elif above - below >= count:
            near = np.arange(count)
        else:
            near = np.arange(below, above) % count
        s = arc[rows, None]
        gap = np.full((s.shape[0], near.shape[0]), np.inf)  # arc length from a sample to a block's run
        for shift in (-length, 0.0, length) if closed else (0.0,):
            gap = np.minimum(gap, np.maximum(np.maximum(lo[near] + shift - s, s - hi[near] - shift), 0.0))
        px, py, c, sn = xy[0, rows, None], xy[1, rows, None], cs[0, rows, None], cs[1, rows, None]
        ex, ey, rho = centres[0, near] - px, centres[1, near] - py, radii[near] - half
        a = ex * c + ey * sn
        b = -ex * sn + ey * c
        for side, lateral in enumerate((b, -b)):
            inward = lateral + rho
            met = (inward > 0.0) & (gap <= reach)
            least = np.where(met, (a * a + lateral * lateral - rho * rho) / (2.0 * np.where(met, inward, 1.0)), np.inf)
            out[side, rows] = np.minimum(out[side, rows], np.maximum(least, 0.0).min(axis=1))
    return out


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
def closest(
    path: PathTables,
    px: float,
    py: float,
    s_prev: float = 0.0,
    window: float = -1.0,
    keep: float = np.inf,
    within: float = np.inf,
) -> float:
    """Arc length of the point of the path closest to ``(px, py)``: scan, then one Newton step (global searches).

    With ``window > 0`` only samples within ``window`` [m] of arc length of ``s_prev`` are scanned
    (tracking a previous projection, which keeps it continuous where a path crosses itself);
    otherwise the whole path is. When tracking, the distance of the sample at ``s_prev`` bounds the
    scan from its start (see :func:`_scan`). A finite ``keep`` [m] keeps the point within that arc
    length of ``s_prev`` (the window, at a reset): the Newton step goes at most a sample's spacing
    (the nearest point of the window lies within one of its nearest sample, while the step grows to
    ten times the distance along the path near a centre of curvature) and stops there (where the
    nearest sample is the window's last, the nearest point of the window is its end). Only samples
    nearer than ``within`` [m] count: where there is none, -1 (the bound skips most blocks of a scan
    that then finds nothing). ``keep`` and ``within`` are numbers, not flags, so that every caller
    shares one compiled function (a literal ``True`` compiles one of its own).
    """
    table = path.table
    count = path.search_idx.shape[0]
    spacing = path.search_idx[1] * path.h if count > 1 else path.length
    bound = within
    if window > 0.0:
        half = int(window / spacing) + 1
        centre = int(round(s_prev / spacing))
        first, last = centre - half, centre + half + 1
        c = centre % count if path.closed else min(max(centre, max(first, 0)), min(last, count) - 1)
        at_centre = np.sqrt((px - path.search_xy[0, c]) ** 2 + (py - path.search_xy[1, c]) ** 2) + _BOUND_MARGIN
        bound = min(bound, at_centre)
    else:
        first, last = 0, count
    best = within * within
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
    if within < np.inf and not best < within * within:
        return -1.0
    k = path.search_idx[m]
    ex = px - table[k, 0]
    ey = py - table[k, 1]
    c = path.search_cs[0, m]
    sn = path.search_cs[1, m]
    along = ex * c + ey * sn
    lateral = -ex * sn + ey * c
    step = along / max(1.0 - table[k, 3] * lateral, 0.1)  # Newton step on (p - c(s)) . t(s) = 0
    if keep < np.inf:
        step = min(max(step, -spacing), spacing)
    s = wrap_s(path.length, path.closed, k * path.h + step)
    if keep < np.inf:
        ds = wrap_ds(path.length, path.closed, s - s_prev)
        if ds > keep:
            s = wrap_s(path.length, path.closed, s_prev + keep)
        elif ds < -keep:
            s = wrap_s(path.length, path.closed, s_prev - keep)
    return s


@helper
def search(path: PathTables, px: float, py: float, centre: float, window: float, keep: float, within: float):
    """The point of the path closest to ``(px, py)`` near ``centre``: the scan of :func:`closest` over ``window``
    [m] of arc length (of the samples nearer than ``within`` [m]), refined by Newton's method
    (:func:`track`) where it converges.

    The point stays within ``keep`` [m] of arc length of ``centre``: the refinement is taken only
    there. With ``keep = inf`` it may follow the distance beyond the window, for up to a window more.

    Returns:
        ``(s, frame at s, refined)``; ``s`` is -1 where no sample is nearer than ``within``.
    """
    s = closest(path, px, py, centre, window, keep, within)
    if s < 0.0:
        return s, (0.0, 0.0, 0.0, 0.0, 1.0, 0.0), False
    fr = frame(path, s)
    refined, converged, at = track(path, px, py, s, fr, window)
    if converged and abs(wrap_ds(path.length, path.closed, refined - centre)) <= keep:
        return refined, at, True
    return s, fr, False


@helper
def may_be_nearer(path: PathTables, px: float, py: float, s: float, fr: tuple) -> bool:
    """Whether some point of the path may be nearer to ``(px, py)``, by ``REACQUIRE_MARGIN``, than the
    local closest point ``s`` of frame ``fr`` (:func:`track`'s).

    ``(px, py)`` lies on the normal at ``s``, and its offset along it is compared with the
    clearance of the search sample nearest ``s`` on its side (:func:`clearance_table`), where it
    exceeds the least clearance of that side (mostly it does not: no look-up). ``False`` tells that
    no point of the path within ``2 RESET_WINDOW`` of arc length is nearer by the margin; ``True``,
    that one may be.
    """
    x, y, _, _, c, sn = fr
    lateral = -(px - x) * sn + (py - y) * c
    side = 0 if lateral >= 0.0 else 1
    offset = abs(lateral)
    if offset <= path.clearance_floor[side]:
        return False
    count = path.search_idx.shape[0]
    spacing = path.search_idx[1] * path.h if count > 1 else path.length
    k = int(s / spacing + 0.5)
    if k >= count:  # nearer the path's end than its last sample: the first of a loop, the last of an open path
        k = 0 if path.closed else count - 1
    return offset > path.clearance[side, k]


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
