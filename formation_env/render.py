"""Matplotlib renderer: path, offset paths, robots with heading, formation edges (no display needed)."""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.core.model.config import FormationConfig
from formation_env.core.model.kinematics import reference_pose

__all__ = ["RobotArtists", "Renderer", "draw_paths", "draw_scene", "set_view"]

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
MARGIN = 0.6  # [m] around the path and the robots in the view


def draw_scene(
    ax: Any,
    config: FormationConfig,
    pose: np.ndarray,
    s: np.ndarray | None = None,
    title: str | None = None,
    robots: bool = True,
) -> None:
    """Draw one frame on a matplotlib axis.

    Args:
        ax: the axis.
        config: the env config (path, offsets, graph, robot size).
        pose: ``(N, 3)`` robot poses.
        s: ``(N,)`` virtual-vehicle arc lengths; their reference poses are marked with ``x``.
        title: axis title.
        robots: draw the robots and edges (else only the paths; ``pose`` still sets the view).
    """
    _, pts = draw_paths(ax, config)
    RobotArtists(ax, config, pose, s, robots=robots)
    set_view(ax, pts, pose, title)


def draw_paths(ax: Any, config: FormationConfig) -> tuple[list[Any], np.ndarray]:
    """Draw the static part of a scene: the reference path, its offset copies and the start marker.

    Args:
        ax: the axis.
        config: the env config (path and offsets).

    Returns:
        The line artists, and the ``(M, 2)`` points of the reference path (for :func:`set_view`).
    """
    path = config.resolved_path
    pts = path.sample(600)
    if path.closed:
        pts = np.vstack([pts, pts[:1]])
    lines = ax.plot(pts[:, 0], pts[:, 1], "k-", lw=1.2, label="reference path")
    s_line = np.linspace(0.0, path.length, 600)
    rows = path.evaluate(s_line)
    for q in sorted(set(config.offsets)):
        if q != 0.0:
            off = reference_pose(rows, q)
            lines += ax.plot(off[:, 0], off[:, 1], ":", color="0.6", lw=0.8)
    start = path.position(0.0)
    lines += ax.plot(start[0], start[1], "kx", ms=8)
    return lines, pts


def set_view(ax: Any, pts: np.ndarray, poses: np.ndarray, title: str | None = None) -> None:
    """Equal aspect, axis labels, and limits holding ``pts`` and ``poses`` with a ``MARGIN``.

    Args:
        ax: the axis.
        pts: ``(M, 2)`` path points.
        poses: ``(..., 3)`` robot poses (one frame's or many frames').
        title: axis title.
    """
    xy = np.asarray(poses)[..., :2].reshape(-1, 2)
    ax.set_aspect("equal")
    lo = np.minimum(pts.min(0), xy.min(0)) - MARGIN
    hi = np.maximum(pts.max(0), xy.max(0)) + MARGIN
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)


class RobotArtists:
    """The moving part of a scene: formation edges, robots with heading and label, reference-pose marks.

    Made once, then moved with :meth:`update`, so an animation need not rebuild them every frame.

    Args:
        ax: the axis.
        config: the env config (graph, robot size, path and offsets).
        pose: ``(N, 3)`` robot poses.
        s: ``(N,)`` virtual-vehicle arc lengths; their reference poses are marked with ``x``
            (with ``None`` there are no marks, and :meth:`update` must get ``s=None`` too).
        robots: make the robots and edges (else only the marks).
    """

    def __init__(
        self, ax: Any, config: FormationConfig, pose: np.ndarray, s: np.ndarray | None = None, robots: bool = True
    ):
        from matplotlib.patches import Circle

        self.config = config
        self.edges: list[Any] = []
        self.circles: list[Any] = []
        self.headings: list[Any] = []
        self.labels: list[Any] = []
        self.marks: Any = None
        # created in draw_scene's historical order: artists of equal zorder are drawn in this order
        self.artists: list[Any] = []
        r = config.wheel_base
        for i, j, _ in config.edges if robots else ():
            (line,) = ax.plot(pose[[i, j], 0], pose[[i, j], 1], "-", color="0.35", lw=1.0)
            self.edges.append(line)
            self.artists.append(line)
        for i, (x, y, _) in enumerate(pose if robots else ()):
            circle = ax.add_patch(Circle((x, y), r, facecolor=COLORS[i % len(COLORS)], edgecolor="k", alpha=0.85))
            (heading,) = ax.plot([x, x], [y, y], "-", color="k", lw=1.2)
            label = ax.annotate(f"R{i + 1}", (x, y), ha="center", va="center", fontsize=7, color="w")
            self.circles.append(circle)
            self.headings.append(heading)
            self.labels.append(label)
            self.artists += [circle, heading, label]
        if s is not None:
            (self.marks,) = ax.plot([], [], "x", color="0.2", ms=5)
            self.artists.append(self.marks)
        self.update(pose, s)

    def update(self, pose: np.ndarray, s: np.ndarray | None = None) -> None:
        """Move the artists to ``pose`` and the marks to the reference poses of ``s``.

        Args:
            pose: ``(N, 3)`` robot poses.
            s: ``(N,)`` virtual-vehicle arc lengths (``None`` when made without).
        """
        for line, (i, j, _) in zip(self.edges, self.config.edges):
            line.set_data(pose[[i, j], 0], pose[[i, j], 1])
        reach = 1.6 * self.config.wheel_base
        for circle, heading, label, (x, y, th) in zip(self.circles, self.headings, self.labels, pose):
            circle.center = (x, y)
            heading.set_data([x, x + reach * np.cos(th)], [y, y + reach * np.sin(th)])
            label.xy = (x, y)  # the point it is clipped by
            label.set_position((x, y))  # the text
        if self.marks is not None and s is not None:
            path = self.config.resolved_path
            ref = reference_pose(path.evaluate(s), np.asarray(self.config.offsets))
            self.marks.set_data(ref[:, 0], ref[:, 1])


class Renderer:
    """Draws frames of a running sim; ``human=True`` shows them in a window when one is available."""

    def __init__(self, config: FormationConfig, human: bool = False):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.config = config
        self.human = human
        if human:
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(6, 5))
        else:
            self.fig = Figure(figsize=(6, 5), dpi=80)
            FigureCanvasAgg(self.fig)  # off-screen canvas: no display or pyplot state needed
        self.ax = self.fig.add_subplot(111)

    def draw(self, sim: Any, step: int, copy: int = 0) -> np.ndarray | None:
        """Draw copy ``copy`` of ``sim`` (a batch's; the single env's is copy 0) after ``step`` steps."""
        self.ax.clear()
        t = step * self.config.dt
        draw_scene(self.ax, self.config, sim.pose[copy], sim.s[copy], title=f"t = {t:.2f} s")
        self.fig.canvas.draw()
        if self.human:
            self._plt.pause(0.001)
            return None
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)
