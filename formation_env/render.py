"""Matplotlib renderer: path, offset paths, robots with heading, formation edges (no display needed)."""

from __future__ import annotations

from typing import Any

import numpy as np

from formation_env.core.config import FormationConfig
from formation_env.core.kinematics import reference_pose

__all__ = ["Renderer", "draw_scene"]

COLORS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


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
    path = config.resolved_path
    pts = path.sample(600)
    if path.closed:
        pts = np.vstack([pts, pts[:1]])
    ax.plot(pts[:, 0], pts[:, 1], "k-", lw=1.2, label="reference path")
    s_line = np.linspace(0.0, path.length, 600)
    rows = path.evaluate(s_line)
    for q in sorted(set(config.offsets)):
        if q != 0.0:
            off = reference_pose(rows, q)
            ax.plot(off[:, 0], off[:, 1], ":", color="0.6", lw=0.8)
    start = path.position(0.0)
    ax.plot(start[0], start[1], "kx", ms=8)
    for i, j, _ in config.edges if robots else ():
        ax.plot(pose[[i, j], 0], pose[[i, j], 1], "-", color="0.35", lw=1.0)
    r = config.wheel_base
    for i, (x, y, th) in enumerate(pose if robots else ()):
        color = COLORS[i % len(COLORS)]
        ax.add_patch(_circle((x, y), r, color))
        ax.plot([x, x + 1.6 * r * np.cos(th)], [y, y + 1.6 * r * np.sin(th)], "-", color="k", lw=1.2)
        ax.annotate(f"R{i + 1}", (x, y), ha="center", va="center", fontsize=7, color="w")
    if s is not None:
        ref = reference_pose(path.evaluate(s), np.asarray(config.offsets))
        ax.plot(ref[:, 0], ref[:, 1], "x", color="0.2", ms=5)
    ax.set_aspect("equal")
    lo, hi = np.minimum(pts.min(0), pose[:, :2].min(0)) - 0.6, np.maximum(pts.max(0), pose[:, :2].max(0)) + 0.6
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    if title:
        ax.set_title(title)


def _circle(center: tuple[float, float], radius: float, color: str) -> Any:
    from matplotlib.patches import Circle

    return Circle(center, radius, facecolor=color, edgecolor="k", alpha=0.85)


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

    def draw(self, sim: Any, step: int) -> np.ndarray | None:
        self.ax.clear()
        t = step * self.config.dt
        draw_scene(self.ax, self.config, sim.pose[0], sim.s[0], title=f"t = {t:.2f} s")
        self.fig.canvas.draw()
        if self.human:
            self._plt.pause(0.001)
            return None
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        if self.human:
            self._plt.close(self.fig)
