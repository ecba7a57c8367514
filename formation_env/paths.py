"""The reference paths, public: ``from formation_env.paths import Ellipse`` (or ``formation_env.paths.Ellipse``).

The paths are defined in :mod:`formation_env.core.model.reference_paths` (the pure core); this module
only re-exports them. Every path is parameterised by arc length ``s`` (paper Sec. II-A); a config's
``path`` takes a :class:`Path` or one of the names in :data:`PATHS`.
"""

from __future__ import annotations

from formation_env.core.model.reference_paths import (
    PATHS,
    Circle,
    Ellipse,
    FigureEight,
    Line,
    Path,
    Waypoints,
    make_path,
)

__all__ = ["PATHS", "Circle", "Ellipse", "FigureEight", "Line", "Path", "Waypoints", "make_path"]
