"""Figures of a run: snapshots over the path, errors and speeds over time, the paper's Fig. 5-8, a GIF."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation_env.core.model.config import FormationConfig
from formation_env.core.model.layout import THETA_E, U_R, X_E, Y_E
from formation_env.render import COLORS, RobotArtists, draw_paths, draw_scene, set_view
from formation_env.rollout import Episode


def _figure(*args: Any, **kwargs: Any) -> Any:
    from matplotlib.figure import Figure  # no pyplot: works without a display

    return Figure(*args, **kwargs)


def _draw_snapshots(ax: Any, config: FormationConfig, ep: Episode, times: Sequence[float]) -> None:
    """The path, and the formation (robots, headings, edges) at each of ``times``."""
    t = ep.time
    draw_scene(ax, config, ep.pose.reshape(-1, 3), title="formation snapshots", robots=False)
    for when in times:
        k = min(int(round(when / ep.dt)), len(t) - 1)
        pose = ep.pose[k]
        for i, j, _ in config.edges:
            ax.plot(pose[[i, j], 0], pose[[i, j], 1], "-", color="0.35", lw=1.0)
        for i, (x, y, th) in enumerate(pose):
            ax.plot(
                x, y, "o", color=COLORS[i % len(COLORS)], ms=7, mec="k", label=f"R{i + 1}" if when == times[0] else None
            )
            ax.plot([x, x + 0.25 * np.cos(th)], [y, y + 0.25 * np.sin(th)], "k-", lw=1)
        ax.annotate(
            f"{t[k]:.1f} s",
            pose[:, :2].mean(axis=0),
            fontsize=8,
            ha="center",
            xytext=(0, 12),
            textcoords="offset points",
        )
    ax.legend(fontsize=7, loc="upper left")


def overview_figure(config: FormationConfig, ep: Episode, times: Sequence[float], path: Path) -> Path:
    """Snapshots of the formation at ``times`` over the path, and the error and speed histories."""
    fig = _figure(figsize=(13, 4.2), dpi=110, layout="constrained")
    ax_map, ax_err, ax_speed = fig.subplots(1, 3, width_ratios=[1.2, 1, 1])
    t = ep.time
    _draw_snapshots(ax_map, config, ep, times)
    for i in range(ep.pose.shape[1]):
        color = COLORS[i % len(COLORS)]
        ax_err.plot(t, ep.metrics["formation_error"][:, i], "-", color=color, label=f"R{i + 1} formation")
        ax_err.plot(t, ep.metrics["cross_track_error"][:, i], "--", color=color, label=f"R{i + 1} cross-track")
        ax_speed.plot(t, ep.metrics["speed"][:, i], "-", color=color, label=f"R{i + 1} u_f")
    ax_err.set_yscale("symlog", linthresh=1e-7)  # the NMPC settles to micrometres
    ax_err.axhline(0.05, color="0.5", lw=0.8, ls=":")
    ax_err.set(xlabel="t [s]", ylabel="error [m]", title="formation and cross-track errors")
    ax_err.legend(fontsize=6, ncol=2)
    ax_speed.axhline(config.speed, color="0.5", lw=0.8, ls=":", label="u_o")
    ax_speed.set(xlabel="t [s]", ylabel="speed [m/s]", title="forward speeds (outer fast, inner slow)")
    ax_speed.legend(fontsize=7)
    fig.savefig(path)
    return path


def paper_figures(
    config: FormationConfig, ep: Episode, out: Path, times: Sequence[float], robots: Sequence[int] = (0, 1)
) -> list[Path]:
    """Counterparts of the paper's Fig. 5-8: snapshots, pose errors, formation errors, velocities."""
    t = ep.time
    files = []
    fig = _figure(figsize=(6, 5), dpi=110, layout="constrained")
    _draw_snapshots(fig.subplots(), config, ep, times)
    files.append(out / "fig5_snapshots.png")
    fig.savefig(files[-1])

    fig = _figure(figsize=(10, 3.6), dpi=110, layout="constrained")
    for ax, i in zip(np.atleast_1d(fig.subplots(1, len(robots), sharey=True)), robots):
        o = ep.observations[:, i]
        ax.plot(t, o[:, X_E], label="x_e [m]")
        ax.plot(t, o[:, Y_E], label="y_e [m]")
        ax.plot(t, o[:, THETA_E], label="theta_e [rad]")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set(xlabel="t [s]", title=f"pose errors of R{i + 1}")
        ax.legend(fontsize=7)
    files.append(out / "fig6_pose_errors.png")
    fig.savefig(files[-1])

    fig = _figure(figsize=(6, 3.6), dpi=110, layout="constrained")
    ax = fig.subplots()
    path = config.resolved_path
    for m, (i, j, p) in enumerate(config.edges):
        color = COLORS[m % len(COLORS)]
        ax.plot(
            t,
            path.wrap_difference(ep.s[:, i] - ep.s[:, j] + p),
            "-",
            color=color,
            label=f"e_{i + 1}{j + 1} = s_{i + 1} - s_{j + 1} + p_{i + 1}{j + 1}",
        )
    ax.plot(t, ep.metrics["formation_error"].max(axis=1), ":", color="k", lw=1, label="largest geometric |e| (metric)")
    ax.axhline(0.0, color="0.5", lw=0.6)
    ax.set(xlabel="t [s]", ylabel="[m]", title="formation errors")
    ax.legend(fontsize=7)
    files.append(out / "fig7_formation_errors.png")
    fig.savefig(files[-1])

    fig = _figure(figsize=(10, 3.6), dpi=110, layout="constrained")
    for ax, i in zip(np.atleast_1d(fig.subplots(1, len(robots), sharey=True)), robots):
        ax.plot(t, ep.metrics["speed"][:, i], label="u_f (robot)")
        ax.plot(t, ep.observations[:, i, U_R], "--", label="u_r (eq. (2))")
        ax.axhline(config.speed, color="0.5", lw=0.6, ls=":", label="u_o")
        ax.set(xlabel="t [s]", ylabel="[m/s]", title=f"velocity of R{i + 1} (q = {config.offsets[i]:+.2f} m)")
        ax.legend(fontsize=7)
    files.append(out / "fig8_velocities.png")
    fig.savefig(files[-1])
    return files


def lemma1_figure(config: FormationConfig, ep: Episode, lemma: Any, path: Path) -> Path:
    """Beside Fig. 7: the formation errors, ``J_Sigma*`` of eq. (16) per update, and its rise per update
    against the proof's ``-stage + coupling`` with the terms it neglects (``lemma``: a
    :class:`~controllers.nmpc.lemma.Lemma1Check`)."""
    fig = _figure(figsize=(11, 3.6), dpi=110, layout="constrained")
    ax_e, ax_j, ax_d = fig.subplots(1, 3)
    t = ep.time
    p = config.resolved_path
    for i, j, pij in config.edges:
        ax_e.plot(t, p.wrap_difference(ep.s[:, i] - ep.s[:, j] + pij), label=f"e_{i + 1}{j + 1}")
    ax_e.axhline(0.0, color="0.5", lw=0.6)
    ax_e.set(xlabel="t [s]", ylabel="[m]", title="formation errors (Fig. 7)")
    ax_e.legend(fontsize=7)
    tk = np.asarray(lemma.steps) * config.dt
    ax_j.semilogy(tk, lemma.j_sigma)
    ax_j.set(xlabel="t_k [s]", title="J_Sigma* (eq. (16))")
    ax_d.plot(tk, lemma.rise, ".", ms=3, label="rise J_Sigma*(t_k+1) - J_Sigma*(t_k)")
    ax_d.plot(tk, -lemma.stage + lemma.coupling, "-", lw=0.8, label="-stage + coupling (the proof's bound)")
    ax_d.plot(tk, lemma.terminal, "-", lw=0.8, label="terminal term ((13): <= 0)")
    ax_d.plot(tk, lemma.suboptimality + lemma.mismatch, "-", lw=0.8, label="suboptimality + mismatch")
    out = lemma.outside
    ax_d.plot(tk[out], lemma.rise[out], "rx", ms=3, label=f"outside: {int(out.sum())} of {len(out)}")
    ax_d.set_yscale("symlog", linthresh=1e-12)  # the check's tolerance (controllers.nmpc.lemma.TOLERANCE)
    ax_d.set(xlabel="t_k [s]", title="Lemma 1, measured terms")
    ax_d.legend(fontsize=6)
    fig.savefig(path)
    return path


def animation(config: FormationConfig, ep: Episode, path: Path, every: int = 2, fps: int = 12) -> Path:
    """A GIF of the run (every ``every``-th step), drawn off-screen.

    The artists are made once and the axes, ticks and labels drawn once, with limits holding every
    frame; each frame restores that background and draws only the scene's artists on it (blitting),
    several times cheaper than redrawing the whole figure, and with the same pixels.

    Args:
        config: the env config.
        ep: the episode.
        path: the GIF to write.
        every: draw every ``every``-th step.
        fps: frames per second.

    Returns:
        ``path``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from PIL import Image

    fig = _figure(figsize=(5, 4.2), dpi=72)
    canvas = FigureCanvasAgg(fig)
    ax = fig.subplots()
    frames = range(0, len(ep.pose), every)
    static, pts = draw_paths(ax, config)
    robots = RobotArtists(ax, config, ep.pose[0], ep.s[0])
    set_view(ax, pts, ep.pose[frames], title=f"t = {ep.time[0]:.1f} s")  # not empty: the draw places it
    # the paths too, in a whole-figure draw's order: the robots (zorder 1) sit under them (zorder 2)
    scene = sorted([*static, *robots.artists, ax.title], key=lambda a: a.get_zorder())
    for artist in scene:
        artist.set_animated(True)  # left out of the background
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox)
    images = []
    for k in frames:
        canvas.restore_region(background)
        robots.update(ep.pose[k], ep.s[k])
        ax.title.set_text(f"t = {ep.time[k]:.1f} s")
        for artist in scene:
            ax.draw_artist(artist)
        rgba = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
        images.append(rgba.convert("RGB"))  # opaque, and as PillowWriter hands GIF frames to Pillow
    # as matplotlib's PillowWriter writes it
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path
