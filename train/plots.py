"""Plots of closed-loop runs: the paper's Fig. 5 (pairwise h, log scale) and Fig. 1 (snapshots).

matplotlib is imported inside the functions (rendering only when asked for). Files are written
atomically and never through a symbolic link (:func:`train.config.write_bytes`); whether an existing
file may be replaced is the calling command's decision (``--overwrite``).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from train.config import write_bytes


def _pyplot() -> Any:
    """matplotlib.pyplot on the file-only Agg back-end (imported when a plot is asked for)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    return write_bytes(path, buf.getvalue())


def plot_pairwise_h(pair_h: np.ndarray, dt: float, margin: float, path: str | Path, labels: list[str] | None = None,
                    title: str = "") -> Path:
    """Fig. 5: every pairwise h over time (left) and the minimum over pairs (right), log y, margin line."""
    plt = _pyplot()

    t = np.arange(pair_h.shape[0]) * dt
    fig, ax = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for k in range(pair_h.shape[1]):
        ax[0].semilogy(t, np.maximum(pair_h[:, k], 1e-6), lw=1, label=None if labels is None else labels[k])
    ax[1].semilogy(t, np.maximum(pair_h.min(axis=1), 1e-6), color="k", lw=1.5, label="min over pairs")
    for a in ax:
        a.axhline(margin, color="r", ls="--", lw=1, label=r"margin $\epsilon_1^2$")
        a.set_xlabel("t (s)")
        a.set_ylabel("h (m$^2$)")
        a.grid(True, which="both", alpha=0.3)
    ax[1].legend()
    if labels is not None and len(labels) <= 12:
        ax[0].legend(fontsize=7, ncol=2)
    fig.suptitle(title or "pairwise squared minimum distance h")
    return _save(plt, fig, path)


def plot_min_h(curves: dict[str, tuple[np.ndarray, np.ndarray]], margin: float, path: str | Path,
               title: str = "") -> Path:
    """The smallest pairwise h over time of several runs in one figure (log y, margin line; Fig. 5 right).

    ``curves`` maps a label to ``(t, min_h)``; values are floored at 1e-6 so contact (h = 0) shows."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for label, (t, h) in curves.items():
        ax.semilogy(t, np.maximum(h, 1e-6), lw=1.3, label=label)
    ax.axhline(margin, color="r", ls="--", lw=1, label=r"margin $\epsilon_1^2$")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("min over pairs of h (m$^2$)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title or "smallest pairwise h")
    return _save(plt, fig, path)


def plot_snapshots(shapes: list[Any], poses: np.ndarray, goals: np.ndarray, path: str | Path, every: int = 40,
                   obstacles: tuple[Any, ...] = (), obstacle_poses: np.ndarray | None = None, title: str = "") -> Path:
    """Fig. 1: the robots' exact outlines every ``every`` steps, start 'o', goal '*'."""
    plt = _pyplot()

    fig, ax = plt.subplots(figsize=(8, 5), constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    T = poses.shape[0]
    for k in list(range(0, T, every)) + [T - 1]:
        alpha = 0.25 + 0.75 * k / max(T - 1, 1)
        for i, s in enumerate(shapes):
            b = s.world_boundary(poses[k, i], 200)
            ax.fill(b[:, 0], b[:, 1], color=colors[i % len(colors)], alpha=0.15 * alpha)
            ax.plot(np.r_[b[:, 0], b[0, 0]], np.r_[b[:, 1], b[0, 1]], color=colors[i % len(colors)], lw=0.8,
                    alpha=alpha)
    for i in range(len(shapes)):
        c = colors[i % len(colors)]
        ax.plot(poses[:, i, 0], poses[:, i, 1], color=c, lw=0.8, ls=":")
        ax.plot(*poses[0, i, :2], "o", color=c)
        ax.plot(*goals[i], "*", color=c, ms=10)
    for o, p in zip(obstacles, obstacle_poses if obstacle_poses is not None else []):
        b = o.world_boundary(p)
        ax.fill(b[:, 0], b[:, 1], color="0.4")
    ax.set_aspect("equal")
    ax.set_title(title)
    return _save(plt, fig, path)


def animate(shapes: list[Any], poses: np.ndarray, goals: np.ndarray, path: str | Path, every: int = 4,
            fps: int = 20) -> Path:
    """A GIF of the run (one frame every ``every`` steps)."""
    import imageio.v2 as imageio
    plt = _pyplot()

    lo = poses[:, :, :2].min(axis=(0, 1)) - 3
    hi = poses[:, :, :2].max(axis=(0, 1)) + 3
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    frames = []
    fig, ax = plt.subplots(figsize=(6, 4), dpi=80)
    for k in range(0, poses.shape[0], every):
        ax.clear()
        for i, s in enumerate(shapes):
            b = s.world_boundary(poses[k, i], 120)
            ax.fill(b[:, 0], b[:, 1], color=colors[i % len(colors)], alpha=0.6)
            ax.plot(*goals[i], "*", color=colors[i % len(colors)])
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy())
    plt.close(fig)
    buf = io.BytesIO()
    imageio.mimsave(buf, frames, format="GIF", duration=1.0 / fps)
    return write_bytes(path, buf.getvalue())
