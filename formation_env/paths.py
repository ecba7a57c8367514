"""Reference paths (re-exported from :mod:`formation_env.core.paths`)."""

from formation_env.core.paths import PATHS, Circle, Ellipse, FigureEight, Line, Path, Waypoints, make_path

__all__ = ["Path", "Ellipse", "Circle", "Line", "FigureEight", "Waypoints", "make_path", "PATHS"]
