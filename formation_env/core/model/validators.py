"""Small validators for user input: each names the field and the expected value in its ``ValueError``.

Numbers may be Python or numpy scalars (``np.float32(0.4)``, ``np.int64(3)``) and are returned
as Python ``float``/``int`` (so configs compare, hash and reach the compiled kernels with one
type); ``bool`` is never taken as a number, and strings, mappings and sets are never taken as
sequences (``"123"`` is not ``(1, 2, 3)``). Nothing here imports gymnasium or pettingzoo.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Set
from typing import Any

import numpy as np

__all__ = [
    "MAX_COORDINATE",
    "MAX_PATH_LENGTH",
    "real",
    "integer",
    "flag",
    "seed",
    "real_sequence",
    "point",
    "real_array",
]

# [m] bound on world coordinates (path centres, starts, waypoints, poses): double precision still
# resolves 1e-10 m there, so errors computed as differences of coordinates stay exact enough
MAX_COORDINATE = 1e6
# [m] bound on a path's arc length: the evaluation table holds a row every 2 mm, so 1 km is
# 500,000 rows (32 MB with its differences); without a cap Line(1e7) asks for 37 GiB
MAX_PATH_LENGTH = 1e3

_OPEN = {None: (False, False), "lo": (True, False), "hi": (False, True), "both": (True, True)}


def _show(value: Any) -> str:
    """``repr`` cut to a readable length (a 400-digit integer is no help in a message)."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _interval(lo: float, hi: float, open: str | None) -> str:
    lo_open, hi_open = _OPEN[open]
    left = "(" if lo_open or lo == -math.inf else "["
    right = ")" if hi_open or hi == math.inf else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def _kind(lo: float, open: str | None) -> str:
    if lo > 0 or (lo == 0 and _OPEN[open][0]):
        return "a positive number"
    if lo == 0:
        return "a non-negative number"
    return "a number"


def real(
    name: str, value: Any, lo: float = -math.inf, hi: float = math.inf, open: str | None = None, unit: str = ""
) -> float:
    """``value`` as a finite ``float`` within ``[lo, hi]``.

    Args:
        name: the field, first word of the error message.
        lo, hi: bounds (inclusive unless ``open`` says otherwise).
        open: ``"lo"``, ``"hi"`` or ``"both"``: which bounds are excluded.
        unit: appended to the expected range in the message, e.g. ``"m/s"``.

    Raises:
        ValueError: for a non-number (``bool`` included), NaN, infinity or a value out of range.
    """
    lo_open, hi_open = _OPEN[open]
    try:
        v = float(value) if _is_number(value) else math.nan
    except OverflowError:  # an int beyond the float range
        v = math.nan
    ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and (v < hi if hi_open else v <= hi)
    if not ok:
        where = "" if lo == -math.inf and hi == math.inf else f" in {_interval(lo, hi, open)}"
        kind = "a finite number" if not where else _kind(lo, open)
        raise ValueError(f"{name}: expected {kind}{where}{f' [{unit}]' if unit else ''}, got {_show(value)}")
    return v


def integer(name: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an ``int`` within ``[lo, hi]``; Python and numpy integers only (no bools, no floats)."""
    ok = isinstance(value, (numbers.Integral, np.integer)) and not isinstance(value, (bool, np.bool_))
    if ok:
        v = int(value)
        ok = (lo is None or v >= lo) and (hi is None or v <= hi)
    if not ok:
        if lo == 1 and hi is None:
            expected = "a positive integer"
        elif lo == 0 and hi is None:
            expected = "a non-negative integer"
        else:
            expected = f"an integer in [{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}]"
        raise ValueError(f"{name}: expected {expected}, got {_show(value)}")
    return v


def flag(name: str, value: Any) -> bool:
    """``value`` as a ``bool``: ``True``/``False`` (or numpy's) only, never ``"False"`` or ``1``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: expected True or False, got {_show(value)}")
    return bool(value)


def seed(name: str, value: Any) -> int | None:
    """A random seed: ``None`` or a non-negative integer."""
    if value is None:
        return None
    ok = isinstance(value, (numbers.Integral, np.integer)) and not isinstance(value, (bool, np.bool_)) and value >= 0
    if not ok:
        raise ValueError(f"{name}: expected None or a non-negative integer, got {_show(value)}")
    return int(value)


def _items(name: str, values: Any) -> list[Any]:
    """The elements of a list, tuple or 1-D array; anything else (str, dict, set, scalar) is refused."""
    if isinstance(values, np.ndarray):
        if values.ndim != 1:
            raise ValueError(f"{name}: expected a 1-D sequence of numbers, got an array shaped {values.shape}")
        return list(values)
    if isinstance(values, (str, bytes, Mapping, Set)) or not isinstance(values, (list, tuple)):
        raise ValueError(f"{name}: expected a list or tuple of numbers, got {_show(values)}")
    return list(values)


def real_sequence(
    name: str,
    values: Any,
    length: int | None = None,
    lo: float = -math.inf,
    hi: float = math.inf,
    open: str | None = None,
    unit: str = "",
    max_length: int | None = None,
) -> tuple[float, ...]:
    """``values`` as a tuple of finite floats, each as :func:`real` checks it.

    Args:
        length: exact number of values required (``None``: any, up to ``max_length``).
    """
    items = _items(name, values)
    if length is not None and len(items) != length:
        raise ValueError(f"{name}: expected {length} values, got {len(items)}")
    if max_length is not None and len(items) > max_length:
        raise ValueError(f"{name}: expected at most {max_length} values, got {len(items)}")
    return tuple(real(f"{name}[{k}]", v, lo, hi, open, unit) for k, v in enumerate(items))


def point(name: str, value: Any) -> np.ndarray:
    """A world point ``(x, y)`` [m] with finite coordinates within ``MAX_COORDINATE``."""
    return np.array(real_sequence(name, value, 2, -MAX_COORDINATE, MAX_COORDINATE, unit="m"))


def action_array(name: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array, refused unless its dtype is boolean, integer or real floating.

    ``np.asarray(x, dtype=float)`` would take complex numbers (dropping the imaginary part), strings
    (parsing them), dates, durations and structured records without a word.
    """
    arr = np.asarray(value)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"{name}: expected real numbers, got an array of dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def real_array(name: str, value: Any, shape: tuple[int, ...], bound: float = math.inf) -> np.ndarray:
    """A float64 copy of a numeric array of exactly ``shape`` with finite entries ``|x| <= bound``.

    Booleans, strings and objects are refused (``np.asarray(["1"], float)`` would parse them).
    """
    if isinstance(value, (str, bytes, Mapping, Set)):
        raise ValueError(f"{name}: expected a numeric array shaped {shape}, got {_show(value)}")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ValueError(f"{name}: expected a numeric array shaped {shape}") from exc
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected a numeric array shaped {shape}, got dtype {arr.dtype}")
    if arr.shape != shape:
        raise ValueError(f"{name}: expected finite values shaped {shape}, got {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values shaped {shape}, got non-finite entries")
    if np.any(np.abs(arr) > bound):
        raise ValueError(f"{name}: expected values within +-{bound:g}, got {np.max(np.abs(arr)):g}")
    return arr


def edge_triples(name: str, edges: Any, bound: float = MAX_PATH_LENGTH) -> tuple[tuple[int, int, float], ...]:
    """Formation edges ``(i, j, p_ij)``: integer robot indices (no floats, no bools), a finite spacing [m]."""
    if isinstance(edges, np.ndarray):
        if edges.ndim != 2:
            raise ValueError(f"{name}: expected a list of (i, j, p_ij) triples, got an array shaped {edges.shape}")
        items = list(edges)
    elif isinstance(edges, (list, tuple)):
        items = list(edges)
    else:
        raise ValueError(f"{name}: expected a list of (i, j, p_ij) triples, got {_show(edges)}")
    out = []
    for k, edge in enumerate(items):
        if not isinstance(edge, (list, tuple, np.ndarray)) or len(edge) != 3:
            raise ValueError(f"{name}: expected a list of (i, j, p_ij) triples, got {_show(edge)} at position {k}")
        i, j, p = edge
        out.append(
            (
                integer(f"{name}[{k}] robot index i", i, 0),
                integer(f"{name}[{k}] robot index j", j, 0),
                real(f"{name}[{k}] spacing p_ij", p, -bound, bound, unit="m"),
            )
        )
    return tuple(out)


def waypoint_array(name: str, points: Any, max_points: int = 100_000) -> np.ndarray:
    """Waypoints shaped ``(k, 2)`` [m]: numeric, finite, within ``MAX_COORDINATE``, at most ``max_points``."""
    if isinstance(points, (str, bytes, Mapping, Set)):
        raise ValueError(f"{name}: expected points shaped (k, 2), got {_show(points)}")
    try:
        arr = np.asarray(points)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise ValueError(f"{name}: expected points shaped (k, 2), got a ragged sequence") from exc
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name}: points must be shaped (k, 2), got {arr.shape}")
    if arr.dtype.kind not in "iuf":
        raise ValueError(f"{name}: expected numeric points shaped (k, 2), got dtype {arr.dtype}")
    if len(arr) > max_points:
        raise ValueError(f"{name}: expected at most {max_points} points, got {len(arr)}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)) or np.any(np.abs(arr) > MAX_COORDINATE):
        raise ValueError(f"{name}: points must be finite, with coordinates within +-{MAX_COORDINATE:g} m")
    return arr


def path_length(name: str, length: float) -> None:
    """Refuse a path longer than ``MAX_PATH_LENGTH`` before its arc-length table is allocated."""
    if not length <= MAX_PATH_LENGTH:
        raise ValueError(
            f"{name}: the path is {length:.4g} m long, expected at most {MAX_PATH_LENGTH:g} m "
            "(its arc-length table holds a row every 2 mm)"
        )
