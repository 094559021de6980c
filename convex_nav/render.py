"""Drawing the environment: ``rgb_array`` frames (matplotlib Agg, headless) and a ``human`` window.

Imported only when a render mode asks for it (``ConvexNavEnv.render``), so matplotlib is needed only
then (the ``[render]`` extra). Shapes are drawn exactly: polygons by their vertices, strictly convex
shapes by ``RENDER_SAMPLES`` boundary points; goals are crosses in the robot's colour with a dashed
outline of the robot there, trails are the centre's path since reset (as of the frames drawn).

:func:`record_episode` runs an episode and writes it as a GIF (or an MP4 when ``imageio-ffmpeg`` is
installed); :func:`save_animation` writes given frames; :func:`save_png` writes one frame.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon
from numpy.typing import NDArray

if TYPE_CHECKING:
    from convex_nav.env import ConvexNavEnv

__all__ = ["RENDER_SAMPLES", "Renderer", "agent_colors", "record_episode", "save_animation", "save_png"]

RENDER_SAMPLES = 256
"""Boundary points drawn for a strictly convex shape."""
_OBSTACLE_FACE = (0.45, 0.45, 0.48)
_TRAIL_MAX = 2000


def agent_colors(n: int) -> list[tuple[float, float, float]]:
    """``n`` distinct opaque RGB colours (tab10 without its grey, kept for obstacles; then evenly
    spaced hues)."""
    from matplotlib import colormaps

    if n <= 9:
        cmap = colormaps["tab10"]
        return [tuple(float(c) for c in cmap(k if k < 7 else k + 1)[:3]) for k in range(n)]  # type: ignore[misc]
    hsv = colormaps["hsv"]
    return [tuple(float(c) for c in hsv(k / n)[:3]) for k in range(n)]  # type: ignore[misc]


def _body_outline(shape: Any) -> NDArray[np.float64]:
    pts = shape.boundary(RENDER_SAMPLES)
    return np.asarray(pts, dtype=np.float64)


def _place(body: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.float64]:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return body @ np.array([[c, s], [-s, c]]) + pose[:2]


class Renderer:
    """Matplotlib drawing of one environment; artists are built once and updated per frame."""

    def __init__(self, env: ConvexNavEnv, mode: str = "rgb_array", size_px: int = 640) -> None:
        if mode not in ("rgb_array", "human"):
            raise ValueError(f"mode: must be 'rgb_array' or 'human', got {mode!r}")
        self.mode = mode
        self.size_px = int(size_px)
        dpi = 100
        if mode == "human":
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(self.size_px / dpi, self.size_px / dpi), dpi=dpi)
        else:
            self._plt = None  # type: ignore[assignment]
            self.fig = Figure(figsize=(self.size_px / dpi, self.size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.0, 0.0, 1.0, 1.0))
        self.ax.set_axis_off()
        L = float(env.scenario.extent) + 1.0
        # line widths and marks shrink with the arena (points per metre), so that a world of a thousand robots
        # stays readable: unchanged up to ~9 m half-width (the default scenarios), ~0.1x at 1024 robots
        k = min(1.0, self.size_px * 72.0 / dpi / (2.0 * L) / 25.0)
        lw = self._lw = max(k, 0.3)
        self.ax.set_xlim(-L, L)
        self.ax.set_ylim(-L, L)
        self.ax.set_aspect("equal")
        self.fig.patch.set_facecolor("white")
        world = env.world
        n = len(world.agents)
        self.colors = agent_colors(n)
        self._bodies = [_body_outline(s) for s in world.shapes]
        darker = [tuple(0.6 * np.array(c)) for c in self.colors]
        self._trails: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self._trail_lines = [
            self.ax.add_line(Line2D([], [], color=self.colors[i], lw=1.2 * lw, alpha=0.6, zorder=2)) for i in range(n)
        ]
        self._goal_outlines: list[Any] = [
            self.ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, fill=False, ec=self.colors[i], ls="--", lw=0.8 * lw, zorder=1))
            for i in range(n)
        ]
        self._goal_marks = [
            self.ax.add_line(Line2D([], [], marker="x", ms=max(8 * k, 2.0), mew=max(2 * k, 0.5), color=self.colors[i], ls="none", zorder=3))
            for i in range(n)
        ]
        self._patches: list[Any] = [
            self.ax.add_patch(Polygon(np.zeros((3, 2)), closed=True, fc=self.colors[i], ec=darker[i], lw=1.0 * lw, zorder=5))
            for i in range(n)
        ]
        self._headings = [self.ax.add_line(Line2D([], [], color="white", lw=1.5 * lw, zorder=6)) for _ in range(n)]
        self._obstacle_patches: list[Any] = []
        self._obstacles_drawn: tuple[Any, ...] | None = None
        self._label = self.ax.text(0.01, 0.99, "", transform=self.ax.transAxes, va="top", ha="left", fontsize=9, zorder=10)
        if mode == "human":
            self._plt.show(block=False)

    # --- per episode / frame ---------------------------------------------------------------------
    def reset(self) -> None:
        for t in self._trails:
            t.clear()

    def _sync_obstacles(self, world: Any) -> None:
        if self._obstacles_drawn is world.obstacles:
            return
        for p in self._obstacle_patches:
            p.remove()
        self._obstacle_patches = [
            self.ax.add_patch(Polygon(_place(np.asarray(ob.vertices), pose), closed=True, fc=_OBSTACLE_FACE, ec="black", lw=0.8 * self._lw, zorder=4))
            for ob, pose in zip(world.obstacles, world.obstacle_poses)
        ]
        self._obstacles_drawn = world.obstacles

    def draw(self, env: ConvexNavEnv) -> NDArray[np.uint8] | None:
        """Draw the current state; an (H, W, 3) uint8 frame in ``rgb_array`` mode, else None."""
        world = env.world
        self._sync_obstacles(world)
        goal_theta = world.poses[:, 2] if world.goal_headings is None else world.goal_headings
        for i, pose in enumerate(world.poses):
            pts = _place(self._bodies[i], pose)
            self._patches[i].set_xy(pts)
            trail = self._trails[i]
            trail.append((float(pose[0]), float(pose[1])))
            if len(trail) > _TRAIL_MAX:
                del trail[0]
            xs, ys = zip(*trail)
            self._trail_lines[i].set_data(xs, ys)
            g = world.goals[i]
            self._goal_marks[i].set_data([g[0]], [g[1]])
            self._goal_outlines[i].set_xy(_place(self._bodies[i], np.array([g[0], g[1], goal_theta[i]])))
            r = 0.6 * float(np.max(np.linalg.norm(self._bodies[i], axis=1)))
            self._headings[i].set_data([pose[0], pose[0] + r * np.cos(pose[2])], [pose[1], pose[1] + r * np.sin(pose[2])])
        self._label.set_text(f"{env.scenario.name}  t = {env.cycles * world.dt:.1f} s")
        if self.mode == "human":
            self.fig.canvas.draw_idle()
            self.fig.canvas.flush_events()
            self._plt.pause(1.0 / env.metadata["render_fps"])
            return None
        canvas = self.fig.canvas
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()  # type: ignore[attr-defined]

    def world_to_pixel(self, xy: Sequence[float]) -> tuple[int, int]:
        """(row, column) of the frame pixel showing world point ``xy``."""
        x, y = self.ax.transData.transform(np.asarray(xy, dtype=float))
        h = round(self.fig.get_figheight() * self.fig.dpi)
        return int(h - y), int(x)

    def close(self) -> None:
        if self._plt is not None:
            self._plt.close(self.fig)
        self.fig.clear()


# --- files -------------------------------------------------------------------------------------
def save_png(frame: NDArray[np.uint8], path: str | Path) -> Path:
    """Write one ``rgb_array`` frame as a PNG."""
    import matplotlib.image

    p = Path(path)
    matplotlib.image.imsave(p, np.asarray(frame, dtype=np.uint8))
    return p


def save_animation(frames: Sequence[NDArray[np.uint8]], path: str | Path, fps: int = 10) -> Path:
    """Write frames as ``.gif`` (Pillow) or ``.mp4`` (needs ``imageio-ffmpeg``), by the suffix."""
    import imageio.v2 as imageio

    p = Path(path)
    if not frames:
        raise ValueError("frames: nothing to write")
    suffix = p.suffix.lower()
    if suffix == ".gif":
        imageio.mimsave(p, [np.asarray(f, dtype=np.uint8) for f in frames], duration=1000.0 / fps, loop=0)
    elif suffix == ".mp4":
        try:
            writer = imageio.get_writer(p, fps=fps, codec="libx264", macro_block_size=1)
        except (ImportError, ValueError) as exc:
            raise ValueError(f"path: writing MP4 needs imageio-ffmpeg ({exc}); use a .gif path") from None
        with writer:
            for f in frames:
                writer.append_data(np.asarray(f, dtype=np.uint8))
    else:
        raise ValueError(f"path: the suffix must be .gif or .mp4, got {p.name!r}")
    return p


def record_episode(
    env: ConvexNavEnv,
    path: str | Path,
    policy: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
    seed: int | None = None,
    max_steps: int | None = None,
    fps: int | None = None,
) -> int:
    """Run one episode of an ``rgb_array`` env and write it as an animation; returns the frame count.

    ``policy(observations) -> actions``; without one, actions are sampled from the action spaces
    (seeded from ``seed``).
    """
    if env.render_mode != "rgb_array":
        raise ValueError(f"env: record_episode needs render_mode='rgb_array', got {env.render_mode!r}")
    obs, _ = env.reset(seed=seed)
    if policy is None:
        for k, a in enumerate(env.possible_agents):
            env.action_space(a).seed(None if seed is None else seed + k)

        def policy(_: dict[str, Any]) -> dict[str, Any]:
            return {a: env.action_space(a).sample() for a in env.agents}

    frames = [env.render()]
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps):
        obs, *_ = env.step(policy(obs))
        frames.append(env.render())
        steps += 1
    save_animation([f for f in frames if f is not None], path, fps or env.metadata["render_fps"])
    return len(frames)
