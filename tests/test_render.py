"""Rendering: headless frames of every scenario show each robot where it is; animations are written."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from convex_nav.env import ConvexNavEnv
from convex_nav.scenarios import SCENARIOS

pytest.importorskip("matplotlib")

SMALL = {"circle_swap": {"n_agents": 6}, "random": {"n_agents": 5, "n_obstacles": 3}}


def _interior_point(shape, pose) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The centroid of the world boundary: inside a convex shape."""
    return shape.world_boundary(pose, 512).mean(axis=0)


def _assert_robots_drawn(env: ConvexNavEnv, frame: np.ndarray) -> None:
    r = env.renderer
    w = env.world
    h, wpx, _ = frame.shape
    for i, (shape, pose) in enumerate(zip(w.shapes, w.poses)):
        want = np.array(r.colors[i]) * 255
        row, col = r.world_to_pixel(_interior_point(shape, pose))
        assert 0 <= row < h and 0 <= col < wpx, f"{w.agents[i]} is off the frame"
        # a small neighbourhood (the heading line is white): most pixels are the robot's colour
        patch = frame[max(row - 2, 0) : row + 3, max(col - 2, 0) : col + 3].reshape(-1, 3).astype(float)
        close = np.linalg.norm(patch - want, axis=1) < 40
        assert close.mean() >= 0.4, f"{w.agents[i]} not drawn at its pose"


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_renders_headless(name: str) -> None:
    env = ConvexNavEnv(name, render_mode="rgb_array", **SMALL.get(name, {}))
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    non_white = np.any(frame < 240, axis=2).mean()
    assert 0.005 < non_white < 0.9  # not blank, not a solid fill
    _assert_robots_drawn(env, frame)
    # after moving, the robots are drawn at their new poses
    for a in env.possible_agents:
        env.action_space(a).seed(0)
    for _ in range(15):
        env.step({a: env.action_space(a).sample() for a in env.agents})
    frame2 = env.render()
    _assert_robots_drawn(env, frame2)
    assert not np.array_equal(frame, frame2)
    env.close()


def test_strictly_convex_boundary_is_drawn_exactly() -> None:
    """Robot 1 of Fig. 1b, a p = 4 superellipse: just inside its true boundary along the diagonal is
    its colour, just outside is not (an ellipse or a coarse polygon would get one of them wrong)."""
    env = ConvexNavEnv("paper_convex", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    r, w = env.renderer, env.world
    shape, pose = w.shapes[0], w.poses[0]
    t = np.pi / 4
    tip = np.array([shape.a * np.sqrt(np.cos(t)), shape.b * np.sqrt(np.sin(t))])  # boundary point
    c, s = np.cos(pose[2]), np.sin(pose[2])
    R = np.array([[c, -s], [s, c]])
    want = np.array(r.colors[0]) * 255
    inside = frame[r.world_to_pixel(pose[:2] + R @ (0.85 * tip))].astype(float)
    outside = frame[r.world_to_pixel(pose[:2] + R @ (1.2 * tip))].astype(float)
    assert np.linalg.norm(inside - want) < 40
    assert np.linalg.norm(outside - want) > 100


def test_obstacles_are_drawn() -> None:
    env = ConvexNavEnv("narrow_gap", render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    w, r = env.world, env.renderer
    for pose in w.obstacle_poses:
        px = frame[r.world_to_pixel(pose[:2])].astype(float)
        assert np.linalg.norm(px - np.array([0.45, 0.45, 0.48]) * 255) < 30


def test_a_thousand_robots_render_readably() -> None:
    """At 1024 robots among 128 obstacles (random, a 170 m arena) the marks and lines shrink with the arena
    instead of covering it: at least 80 % of the robots show their own colour within 2 pixels of their centre
    and at most 20 % of the frame is ink (with the marks and lines of a 9 m arena: 27 % and 34 %)."""
    env = ConvexNavEnv("random", n_agents=1024, n_obstacles=128, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render().astype(float)
    r = env.renderer

    def seen(i: int, p: np.ndarray) -> bool:
        y, x = r.world_to_pixel(p[:2])
        win = frame[max(0, y - 2): y + 3, max(0, x - 2): x + 3].reshape(-1, 3)
        return bool(np.min(np.linalg.norm(win - 255 * np.array(r.colors[i]), axis=1)) < 40)

    assert sum(seen(i, p) for i, p in enumerate(env.world.poses)) >= 0.8 * 1024
    assert (frame.sum(-1) < 3 * 250).mean() <= 0.2


def test_render_without_mode_returns_none() -> None:
    env = ConvexNavEnv("paper_convex")
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_record_episode_writes_a_gif(tmp_path: Path) -> None:
    pytest.importorskip("imageio")
    import imageio.v2 as imageio

    from convex_nav.render import record_episode, save_animation

    env = ConvexNavEnv("circle_swap", render_mode="rgb_array", n_agents=4)
    path = tmp_path / "ep.gif"
    n = record_episode(env, path, seed=0, max_steps=5)
    assert n == 6 and path.stat().st_size > 1000
    frames = imageio.mimread(path)
    assert len(frames) == 6 and frames[0].shape[:2] == (640, 640)
    with pytest.raises(ValueError, match="suffix"):
        save_animation([np.zeros((4, 4, 3), np.uint8)], tmp_path / "x.avi")
    with pytest.raises(ValueError, match="render_mode"):
        record_episode(ConvexNavEnv("paper_convex"), tmp_path / "y.gif")
