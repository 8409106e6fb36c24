"""Pictures of a closed-loop run (docs/navigation.md): each goal's trajectory over the ground truth and over the
map the robot had, and a strip of camera frames beside the map around the robot."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..core.grid import GridMap  # noqa: E402

CMAP = "RdYlBu"  # red untraversable .. blue traversable, as the overlays


def _map_image(ax, grid: GridMap | None) -> None:
    if grid is None:
        return
    shown = np.ma.masked_invalid(grid.traversability)
    ax.imshow(shown, origin="lower", extent=grid.extent(), cmap=CMAP, vmin=0, vmax=1, interpolation="nearest")


def goal_figure(path: Path, origin: np.ndarray, resolution: float, truth: np.ndarray, obstacle: np.ndarray,
                grid: GridMap | None, trajectory: list, plan: np.ndarray | None, goal, title: str) -> None:
    """Left: the ground truth (traction; obstacles black) with the trajectory; right: the robot's map then."""
    traj = np.asarray(trajectory, float).reshape(-1, 2)
    pts = np.vstack([traj, np.asarray(goal, float)[None]])
    lo, hi = pts.min(0) - 6.0, pts.max(0) + 6.0
    H, W = truth.shape
    extent = (origin[0] - resolution / 2, origin[0] + (W - 0.5) * resolution,
              origin[1] - resolution / 2, origin[1] + (H - 0.5) * resolution)
    fig, axes = plt.subplots(1, 2, figsize=(11, 5.2), constrained_layout=True)
    shown = np.where(obstacle, np.nan, truth)
    axes[0].set_facecolor("black")
    axes[0].imshow(np.ma.masked_invalid(shown), origin="lower", extent=extent, cmap=CMAP, vmin=0, vmax=1,
                   interpolation="nearest")
    axes[0].set_title("ground truth (traction; obstacles black)")
    axes[1].set_facecolor("0.85")
    _map_image(axes[1], grid)
    axes[1].set_title("the robot's map at the end (grey: unknown)")
    for ax in axes:
        ax.plot(traj[:, 0], traj[:, 1], "-", color="black", lw=1.6, label="trajectory")
        if plan is not None and len(plan):
            ax.plot(plan[:, 0], plan[:, 1], "--", color="magenta", lw=1.0, label="last plan")
        ax.plot(*traj[0], "o", color="white", mec="black", label="start")
        ax.plot(*goal, "*", color="gold", mec="black", ms=14, label="goal")
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
    axes[0].set_ylabel("y (m)")
    axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def frame_strip(path: Path, frames: list, goal) -> None:
    """Up to 6 moments of a goal: the camera image above the map within 6 m of the robot."""
    if not frames:
        return
    picked = [frames[i] for i in np.linspace(0, len(frames) - 1, min(6, len(frames))).round().astype(int)]
    fig, axes = plt.subplots(2, len(picked), figsize=(2.6 * len(picked), 5.0), squeeze=False, constrained_layout=True)
    for k, (t, image, grid, (x, y, yaw)) in enumerate(picked):
        axes[0, k].imshow(image)
        axes[0, k].set_title(f"{t:.1f} s", fontsize=9)
        axes[0, k].axis("off")
        ax = axes[1, k]
        ax.set_facecolor("0.85")
        _map_image(ax, grid)
        ax.arrow(x, y, 0.8 * np.cos(yaw), 0.8 * np.sin(yaw), width=0.12, color="black")
        ax.plot(*goal, "*", color="gold", mec="black", ms=10)
        ax.set_xlim(x - 6, x + 6)
        ax.set_ylim(y - 6, y + 6)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
    fig.savefig(path, dpi=80)
    plt.close(fig)
