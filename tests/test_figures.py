"""The run's GIF: one frame per ``every`` steps, fixed view, the same pixels as a whole-figure redraw."""

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image, ImageSequence

from formation_apps.figures import animation
from formation_env import make_config
from formation_env.core.model.kinematics import reference_pose
from formation_env.render import RobotArtists, draw_paths, draw_scene, set_view
from formation_env.rollout import Episode


def _episode(steps: int = 9) -> tuple:
    """Robots a little off their references, moving along the path (no sim: only what the GIF reads)."""
    config = make_config("paper-triangle")
    n = config.n_robots
    s = 0.3 * np.arange(steps + 1)[:, None] + np.linspace(0.0, 0.4, n)
    ref = reference_pose(config.resolved_path.evaluate(s.ravel()), np.tile(config.offsets, steps + 1))
    pose = ref.reshape(steps + 1, n, 3) + np.array([0.15, -0.1, 0.3])
    zeros = np.zeros((steps + 1, n))
    ep = Episode(config.dt, pose, s, {}, zeros[1:], np.zeros((steps + 1, n, 3)), zeros[..., None], False, 1.0)
    return config, ep


def _frames(path) -> list[np.ndarray]:
    return [np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(path))]


def test_animation_writes_one_frame_per_every_steps(tmp_path):
    config, ep = _episode(steps=9)
    frames = _frames(animation(config, ep, tmp_path / "run.gif", every=2, fps=12))
    assert len(frames) == 5  # steps 0, 2, 4, 6, 8 of the 10 poses
    assert frames[0].shape == (302, 360, 3)  # 5 x 4.2 in at 72 dpi
    assert Image.open(tmp_path / "run.gif").info["duration"] == 80  # 1000 // 12 ms, in whole centiseconds
    assert not np.array_equal(frames[0], frames[-1])  # the robots moved


def test_animation_frames_match_a_whole_redraw_with_the_fixed_view(tmp_path):
    config, ep = _episode(steps=6)
    gif = _frames(animation(config, ep, tmp_path / "run.gif", every=3))
    fig = Figure(figsize=(5, 4.2), dpi=72)
    canvas = FigureCanvasAgg(fig)
    ax = fig.subplots()
    for n, k in enumerate(range(0, len(ep.pose), 3)):
        ax.clear()
        _, pts = draw_paths(ax, config)
        RobotArtists(ax, config, ep.pose[k], ep.s[k])
        set_view(ax, pts, ep.pose[::3], title=f"t = {ep.time[k]:.1f} s")
        canvas.draw()
        whole = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba()).convert("RGB")
        whole.save(tmp_path / "whole.gif")  # through the same quantisation
        assert np.array_equal(_frames(tmp_path / "whole.gif")[0], gif[n]), f"frame {n}"


def test_robot_artists_update_to_what_a_fresh_draw_gives():
    config, ep = _episode(steps=4)

    def pixels(build) -> np.ndarray:
        fig = Figure(figsize=(4, 3), dpi=60)
        canvas = FigureCanvasAgg(fig)
        build(fig.subplots())
        canvas.draw()
        return np.asarray(canvas.buffer_rgba()).copy()

    def moved(ax) -> None:
        _, pts = draw_paths(ax, config)
        RobotArtists(ax, config, ep.pose[0], ep.s[0]).update(ep.pose[4], ep.s[4])
        set_view(ax, pts, ep.pose[4])

    assert np.array_equal(pixels(lambda ax: draw_scene(ax, config, ep.pose[4], ep.s[4])), pixels(moved))
