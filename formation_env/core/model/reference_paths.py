"""Reference paths parameterised by arc length ``s`` (paper Sec. II-A).

Every path is a smooth planar curve ``c(t)`` with analytic first and second derivatives. At
construction it is re-sampled uniformly in arc length into a dense table of position, tangent
angle and curvature, so that evaluation at any ``s`` is one vectorised gather and a linear blend
(error below 1e-6 m at the default resolution), whatever the curve. Closed paths wrap ``s``
into ``[0, length)``; open paths clamp it to ``[0, length]``.

All functions take arrays of any shape (typically ``(batch, n_robots)``) and broadcast.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from formation_env.core.model import validators
from formation_env.core.model.path_tables import PathTables, evaluate_many, project_many, search_tables

__all__ = [
    "Path",
    "Ellipse",
    "Circle",
    "Line",
    "FigureEight",
    "Waypoints",
    "make_path",
    "PATHS",
]

FloatArray = NDArray[np.float64]

_TABLE_SPACING = 2e-3  # [m] arc-length spacing of the evaluation table
_SEARCH_SPACING = 2e-2  # [m] spacing of the table the closest-point search scans


class Path(ABC):
    """A smooth reference path, evaluated by arc length.

    Subclasses implement :meth:`curve` on a parameter ``t`` in ``[0, t_end]``.

    Attributes:
        length: total arc length [m].
        closed: whether the path is a loop (``s`` wraps) or open (``s`` clamps).
    """

    closed: bool = True
    t_end: float = 2.0 * np.pi

    @abstractmethod
    def curve(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Return ``c(t)``, ``c'(t)`` and ``c''(t)``, each shaped ``t.shape + (2,)``."""

    # ------------------------------------------------------------------ construction
    def _build(self) -> None:
        """Tabulate the curve uniformly in arc length (called once by each subclass)."""
        fine = np.linspace(0.0, self.t_end, 200_001)
        _, d1, _ = self.curve(fine)
        speed = np.hypot(d1[:, 0], d1[:, 1])
        if np.any(speed < 1e-9):
            raise ValueError(f"{type(self).__name__}: the curve has a cusp (zero speed)")
        seg = 0.5 * (speed[1:] + speed[:-1]) * np.diff(fine)  # trapezoid rule
        s_fine = np.concatenate([[0.0], np.cumsum(seg)])
        self.length = float(s_fine[-1])
        validators.path_length(type(self).__name__, self.length)
        n = max(int(np.ceil(self.length / _TABLE_SPACING)), 64)
        s = np.linspace(0.0, self.length, n + 1)
        t = np.interp(s, s_fine, fine)
        c, d1, d2 = self.curve(t)
        theta = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
        cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        kappa = cross / np.hypot(d1[:, 0], d1[:, 1]) ** 3
        self._h = self.length / n
        # columns: x, y, theta (unwrapped), kappa
        self._table = np.stack([c[:, 0], c[:, 1], theta, kappa], axis=-1)
        self._delta = np.diff(self._table, axis=0)
        self._n = n
        stride = max(int(round(_SEARCH_SPACING / self._h)), 1)
        self._search_idx = np.arange(0, n + (0 if self.closed else 1), stride)
        search = search_tables(self._table, self._search_idx, self._h, self.closed)
        self._search_xy = search[0]  # (2, m)
        self._tables = PathTables(
            self._table, self._delta, self._h, self._n, self.length, self.closed, self._search_idx, *search
        )
        self.max_curvature = float(kappa.max())
        self.min_curvature = float(kappa.min())

    # ------------------------------------------------------------------ evaluation
    @property
    def tables(self) -> PathTables:
        """The arc-length tables the compiled kernels read (built once)."""
        return self._tables

    def wrap(self, s: ArrayLike) -> FloatArray:
        """Map ``s`` onto the path: modulo the length if closed, clamped if open."""
        s = np.asarray(s, dtype=np.float64)
        return np.mod(s, self.length) if self.closed else np.clip(s, 0.0, self.length)

    def wrap_difference(self, ds: ArrayLike) -> FloatArray:
        """Shortest signed arc-length difference: into ``[-L/2, L/2)`` on a closed path."""
        ds = np.asarray(ds, dtype=np.float64)
        if not self.closed:
            return ds
        half = 0.5 * self.length
        return np.mod(ds + half, self.length) - half

    def evaluate(self, s: ArrayLike) -> FloatArray:
        """Position, tangent angle and curvature at arc length ``s``.

        Args:
            s: arc lengths [m], any shape ``S``.

        Returns:
            Array shaped ``S + (4,)`` with columns ``x``, ``y`` [m], ``theta`` [rad] (tangent
            angle, continuous along the path) and ``kappa`` [1/m] (signed, positive to the left).
        """
        s = np.asarray(s, dtype=np.float64)
        out = np.empty((s.size, 4))
        evaluate_many(s.ravel(), out, *self._tables)
        return out.reshape(s.shape + (4,))

    def position(self, s: ArrayLike) -> FloatArray:
        """Position ``(x, y)`` at ``s``, shaped ``S + (2,)``."""
        return self.evaluate(s)[..., :2]

    def heading(self, s: ArrayLike) -> FloatArray:
        """Tangent angle theta_p(s) [rad], shaped ``S``."""
        return self.evaluate(s)[..., 2]

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Signed curvature k_p(s) [1/m], shaped ``S``."""
        return self.evaluate(s)[..., 3]

    def project(self, xy: ArrayLike) -> FloatArray:
        """Arc length of the closest point on the path to world points ``xy``.

        A global scan over samples every ~2 cm picks the nearest sample, then one Newton step
        on ``(p - c(s)) . t(s) = 0`` refines it (quadratic convergence: error below 1e-4 m for
        points closer to the path than half its radius of curvature).

        Args:
            xy: points shaped ``S + (2,)``.

        Returns:
            Arc lengths shaped ``S``, wrapped onto the path.
        """
        xy = np.asarray(xy, dtype=np.float64)
        flat = np.ascontiguousarray(xy.reshape(-1, 2))
        out = np.empty(len(flat))
        project_many(flat, out, *self._tables)
        return out.reshape(xy.shape[:-1])

    def frenet(self, s: ArrayLike, xy: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Along-track and lateral (left-positive) offset of ``xy`` from the path point at ``s``."""
        row = self.evaluate(s)
        xy = np.asarray(xy, dtype=np.float64)
        ex, ey = xy[..., 0] - row[..., 0], xy[..., 1] - row[..., 1]
        c, s_ = np.cos(row[..., 2]), np.sin(row[..., 2])
        return ex * c + ey * s_, -ex * s_ + ey * c

    def sample(self, n: int = 400) -> FloatArray:
        """``n`` points evenly spaced in arc length (for drawing), shaped ``(n, 2)``."""
        end = self.length * (1.0 - 1.0 / n) if self.closed else self.length
        return self.position(np.linspace(0.0, end, n))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self._describe()})"

    def _describe(self) -> str:
        return ""


def _rotate(v: FloatArray, angle: float) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


class Ellipse(Path):
    """Ellipse ``x = a cos t, y = b sin t`` rotated by ``rotation``, counter-clockwise.

    The paper's path (Sec. IV) is ``Ellipse(1.5, 1.0, rotation=pi/6)``; it starts at ``t = 0``.
    """

    def __init__(self, a: float, b: float, rotation: float = 0.0, center: Sequence[float] = (0.0, 0.0)):
        a = validators.real("Ellipse: semi-axes a", a, 0.0, validators.MAX_COORDINATE, open="lo", unit="m")
        b = validators.real("Ellipse: semi-axes b", b, 0.0, validators.MAX_COORDINATE, open="lo", unit="m")
        rotation, center = validators.real("Ellipse: rotation", rotation), validators.point("Ellipse: center", center)
        if not (a > 0 and b > 0):
            raise ValueError(f"Ellipse: semi-axes a and b must be positive, got a={a}, b={b}")
        self.a, self.b, self.rotation = float(a), float(b), float(rotation)
        self.center = np.asarray(center, dtype=np.float64)
        self._build()

    def curve(self, t):
        c, s = np.cos(t), np.sin(t)
        p = np.stack([self.a * c, self.b * s], axis=-1)
        d1 = np.stack([-self.a * s, self.b * c], axis=-1)
        return _rotate(p, self.rotation) + self.center, _rotate(d1, self.rotation), _rotate(-p, self.rotation)

    def _describe(self) -> str:
        return f"a={self.a}, b={self.b}, rotation={self.rotation:.4f}"


class Circle(Ellipse):
    """Circle of ``radius`` about ``center``, counter-clockwise, starting at angle 0."""

    def __init__(self, radius: float, center: Sequence[float] = (0.0, 0.0)):
        radius = validators.real("Circle: radius", radius, 0.0, validators.MAX_COORDINATE, open="lo", unit="m")
        center = validators.point("Circle: center", center)
        if not radius > 0:
            raise ValueError(f"Circle: radius must be positive, got {radius}")
        self.radius = float(radius)
        super().__init__(radius, radius, 0.0, center)

    def _describe(self) -> str:
        return f"radius={self.radius}"


class Line(Path):
    """Straight open segment from ``start`` with direction ``heading`` [rad] and ``length`` [m]."""

    closed = False
    t_end = 1.0

    def __init__(self, length: float = 30.0, start: Sequence[float] = (0.0, 0.0), heading: float = 0.0):
        length = validators.real("Line: length", length, 0.0, validators.MAX_PATH_LENGTH, open="lo", unit="m")
        start, heading = validators.point("Line: start", start), validators.real("Line: heading", heading, unit="rad")
        if not length > 0:
            raise ValueError(f"Line: length must be positive, got {length}")
        self.start = np.asarray(start, dtype=np.float64)
        self.direction = np.array([np.cos(heading), np.sin(heading)]) * float(length)
        self.heading_angle = float(heading)
        self._build()

    def curve(self, t):
        t = t[..., None]
        return (
            self.start + t * self.direction,
            np.broadcast_to(self.direction, t.shape[:-1] + (2,)),
            np.zeros(t.shape[:-1] + (2,)),
        )

    def _describe(self) -> str:
        return f"length={self.length:.3f}, heading={self.heading_angle:.4f}"


class FigureEight(Path):
    """Lemniscate of Gerono ``x = a sin t, y = b sin t cos t``, a closed self-crossing loop."""

    def __init__(self, a: float = 2.5, b: float = 3.0, rotation: float = 0.0):
        a = validators.real("FigureEight: a", a, 0.0, validators.MAX_COORDINATE, open="lo", unit="m")
        b = validators.real("FigureEight: b", b, 0.0, validators.MAX_COORDINATE, open="lo", unit="m")
        rotation = validators.real("FigureEight: rotation", rotation, unit="rad")
        if not (a > 0 and b > 0):
            raise ValueError(f"FigureEight: a and b must be positive, got a={a}, b={b}")
        self.a, self.b, self.rotation = float(a), float(b), float(rotation)
        self._build()

    def curve(self, t):
        s, c = np.sin(t), np.cos(t)
        s2, c2 = np.sin(2 * t), np.cos(2 * t)
        p = np.stack([self.a * s, 0.5 * self.b * s2], axis=-1)
        d1 = np.stack([self.a * c, self.b * c2], axis=-1)
        d2 = np.stack([-self.a * s, -2.0 * self.b * s2], axis=-1)
        return _rotate(p, self.rotation), _rotate(d1, self.rotation), _rotate(d2, self.rotation)

    def _describe(self) -> str:
        return f"a={self.a}, b={self.b}"


class Waypoints(Path):
    """A C2 cubic spline through user waypoints (chord-length parameterised).

    Args:
        points: ``(k, 2)`` waypoints [m], at least 2 for an open path and 3 for a closed one.
        closed: close the loop with a periodic spline (the last point joins the first).
    """

    def __init__(self, points: ArrayLike, closed: bool = False):
        # scipy's CubicSpline gives the periodic and natural boundary conditions we need.
        from scipy.interpolate import CubicSpline

        closed = validators.flag("Waypoints: closed", closed)  # "False" is not False
        pts = validators.waypoint_array("Waypoints", points)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"Waypoints: points must be shaped (k, 2), got {pts.shape}")
        if not np.all(np.isfinite(pts)):
            raise ValueError("Waypoints: points must be finite")
        need = 3 if closed else 2
        if len(pts) < need:
            raise ValueError(f"Waypoints: need at least {need} points for closed={closed}, got {len(pts)}")
        if closed and not np.allclose(pts[0], pts[-1]):
            pts = np.vstack([pts, pts[:1]])
        chord = np.hypot(*np.diff(pts, axis=0).T)
        if np.any(chord < 1e-9):
            raise ValueError("Waypoints: consecutive points must be distinct")
        knots = np.concatenate([[0.0], np.cumsum(chord)])
        self.points = pts
        self.closed = bool(closed)
        self.t_end = float(knots[-1])
        self._spline = CubicSpline(knots, pts, bc_type="periodic" if closed else "natural")
        self._build()

    def curve(self, t):
        return self._spline(t), self._spline(t, 1), self._spline(t, 2)

    def _describe(self) -> str:
        return f"{len(self.points)} points, closed={self.closed}"


PATHS = {
    "ellipse": lambda: Ellipse(1.5, 1.0, rotation=np.pi / 6),
    "circle": lambda: Circle(1.5),
    "line": lambda: Line(30.0),
    "figure8": lambda: FigureEight(),
}


def make_path(spec: str | Path) -> Path:
    """Return a path object from a name in :data:`PATHS` or pass a :class:`Path` through."""
    if isinstance(spec, Path):
        return spec
    if isinstance(spec, str) and spec in PATHS:
        return PATHS[spec]()
    raise ValueError(f"path: expected one of {sorted(PATHS)} or a formation_env.paths.Path, got {spec!r}")
