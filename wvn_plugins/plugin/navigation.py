"""The three slots of the closed loop as base classes (docs/navigation.md); numpy only, no torch at import.

Each processed frame's per-pixel traversability and confidence go to the `Mapper`, which
keeps a `GridMap`; the `Planner` turns the map, the robot's pose and a goal into a path;
the `Follower` turns the path into a velocity command. Poses are (x, y, yaw) in the world
frame (metres, radians) except where a camera's full `Pose` is needed (the mapper). The
core checks what each returns (`plugin.boundary`) and names the plugin on error.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..core.grid import GridMap
from .base import Plugin

if TYPE_CHECKING:
    from ..core.geometry import Pose
    from ..core.types import CameraInfo

Pose2D = tuple[float, float, float]  # x, y, yaw


class Mapper(Plugin):
    """Per-pixel traversability and confidence of each processed frame -> a `GridMap`."""

    def update(self, t: float, T_world_base: Pose, camera: CameraInfo, traversability: np.ndarray,
               confidence: np.ndarray, depth: np.ndarray | None = None) -> None:
        """Fuse one frame. `traversability`, `confidence`: H x W float32 in [0, 1] at the camera's size;
        `depth`: H x W metres along each pixel's ray where the source knows them (inf: no surface), or None:
        every pixel is taken to lie on the ground plane z = 0 of the world."""
        raise NotImplementedError

    def map(self, t: float, pose: Pose2D) -> GridMap:
        """The map as it stands at time `t` with the robot at `pose`."""
        raise NotImplementedError


class Planner(Plugin):
    """Map + robot pose + goal -> a path: N x 2 world points from the robot towards the goal, or None."""

    def plan(self, grid: GridMap, pose: Pose2D, goal: tuple[float, float]) -> np.ndarray | None:
        """The path (N >= 1 finite world xy rows, the first near the robot, the last at the goal or, when the
        goal lies off the map, where the map ends towards it); None when no path exists (a bounded search
        that found none: the goal is unreachable on this map)."""
        raise NotImplementedError


class Follower(Plugin):
    """Path + map + robot pose -> a velocity command (forward m/s, turn rate rad/s)."""

    def command(self, grid: GridMap, pose: Pose2D, path: np.ndarray) -> tuple[float, float]:
        raise NotImplementedError
