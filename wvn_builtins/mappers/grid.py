"""Grid mappers: each pixel's traversability projected to the ground and fused, confidence-weighted.

A pixel's point is where its ray meets the surface (the frame's depth, where the source
has it) or the ground plane z = 0. Each cell keeps the sum of the confidences that fell
in it (W) and of confidence x traversability (S): its traversability is S / W, its
confidence min(1, W / full_weight), and it is unknown (NaN, 0) while W < min_weight. With
a decay time, W and S fade by exp(-age / decay), so what has not been seen for a while
becomes unknown again. `local_grid` is a window centred on the robot that moves with it
in whole cells; `global_grid` keeps one fixed grid for the whole mission.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from wvn_plugins import GridMap, Mapper, Params, hookimpl


class _GridParams(Params):
    resolution: float = Field(0.1, gt=0, le=5, description="cell side, m")
    stride: int = Field(4, ge=1, le=64, description="project every stride-th pixel in each direction")
    max_range: float = Field(8.0, gt=0, description="pixels whose point is farther from the camera are left out, m")
    min_weight: float = Field(0.05, gt=0, description="summed confidence below which a cell is unknown")
    full_weight: float = Field(2.0, gt=0, description="summed confidence at which a cell's confidence is 1")


class _Fusion:
    """W and S on a rows x cols grid whose cell (0, 0) has its outer corner at `origin`."""

    def __init__(self, rows: int, cols: int, resolution: float, origin: np.ndarray):
        self.res, self.origin = resolution, np.asarray(origin, np.float64)
        self.W = np.zeros((rows, cols))
        self.S = np.zeros((rows, cols))
        self.t: float | None = None  # of the last decay

    def decay(self, t: float, tau: float | None) -> None:
        if self.t is not None and tau is not None and t > self.t:
            factor = math.exp(-(t - self.t) / tau)
            self.W *= factor
            self.S *= factor
        self.t = t if self.t is None else max(self.t, t)

    def add(self, xy: np.ndarray, trav: np.ndarray, conf: np.ndarray) -> None:
        idx = np.floor((xy - self.origin) / self.res).astype(np.int64)
        rows, cols = self.W.shape
        inside = (idx[:, 0] >= 0) & (idx[:, 1] >= 0) & (idx[:, 0] < cols) & (idx[:, 1] < rows)
        flat = idx[inside, 1] * cols + idx[inside, 0]
        w = conf[inside].astype(np.float64)
        self.W += np.bincount(flat, w, rows * cols).reshape(rows, cols)
        self.S += np.bincount(flat, w * trav[inside], rows * cols).reshape(rows, cols)

    def shift_to(self, origin: np.ndarray) -> None:
        """Move the window to `origin` (a whole number of cells away): what stays in view is kept, the rest is new."""
        dc, dr = np.rint((origin - self.origin) / self.res).astype(int)
        if dc == 0 and dr == 0:
            return
        for grid in (self.W, self.S):
            moved = np.zeros_like(grid)
            rows, cols = grid.shape
            src_r, dst_r = slice(max(dr, 0), rows + min(dr, 0)), slice(max(-dr, 0), rows + min(-dr, 0))
            src_c, dst_c = slice(max(dc, 0), cols + min(dc, 0)), slice(max(-dc, 0), cols + min(-dc, 0))
            if abs(dr) < rows and abs(dc) < cols:
                moved[dst_r, dst_c] = grid[src_r, src_c]
            grid[...] = moved
        self.origin = self.origin + np.array([dc, dr]) * self.res

    def grid(self, t: float, min_weight: float, full_weight: float) -> GridMap:
        known = self.W >= min_weight
        with np.errstate(invalid="ignore", divide="ignore"):
            trav = np.where(known, np.clip(self.S / self.W, 0.0, 1.0), np.nan).astype(np.float32)
        conf = np.where(known, np.minimum(self.W / full_weight, 1.0), 0.0).astype(np.float32)
        return GridMap(origin=self.origin.copy(), resolution=self.res, traversability=trav, confidence=conf, t=t)

    def state(self) -> dict:
        return {"W": self.W.copy(), "S": self.S.copy(), "origin": self.origin.copy(), "t": self.t}

    def load(self, state: dict) -> None:
        self.W, self.S = np.array(state["W"], np.float64), np.array(state["S"], np.float64)
        self.origin = np.array(state["origin"], np.float64)
        self.t = None if state["t"] is None else float(state["t"])


def intrinsics(camera) -> np.ndarray:
    """The camera's K as a 3 x 3 pinhole matrix, or a ValueError naming the camera (an uncalibrated camera's
    camera_info carries K = 0)."""
    try:
        K = np.asarray(camera.K, np.float64)
    except (TypeError, ValueError):
        K = np.zeros(0)
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        shown = K.round(3).tolist() if K.size > 1 else repr(camera.K)
        raise ValueError(f"camera '{camera.name}' has no usable intrinsics: K = {shown}; "
                         "expected a 3 x 3 pinhole matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0 "
                         "(calibrate the camera, or give its K)")
    return K


def project(T_world_camera: np.ndarray, K: np.ndarray, shape: tuple[int, int], stride: int,
            depth: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points (N x 3) of every stride-th pixel, the pixels' flat indices, and their range from the camera.

    Without depth, a pixel's point is where its ray meets the ground plane z = 0 (rays that do not go down are
    left out); with depth (metres along the unit ray), it is the surface's point (inf: none, left out).
    """
    h, w = shape
    v, u = np.mgrid[stride // 2:h:stride, stride // 2:w:stride]
    flat = (v * w + u).ravel()
    rays = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], -1) @ np.linalg.inv(K).T
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    d = rays @ T_world_camera[:3, :3].T
    o = T_world_camera[:3, 3]
    if depth is None:
        down = d[:, 2] < -1e-6
        rng = np.where(down, -o[2] / np.where(down, d[:, 2], -1.0), np.inf)
    else:
        rng = depth.reshape(-1)[flat].astype(np.float64)
    ok = np.isfinite(rng) & (rng > 0)
    return o + rng[ok, None] * d[ok], flat[ok], rng[ok]


class _GridMapper(Mapper):
    Params = _GridParams
    decay_s: float | None = None

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.fusion: _Fusion | None = None

    def _make(self, pose: tuple[float, float, float]) -> _Fusion:
        raise NotImplementedError

    def _follow(self, pose: tuple[float, float, float]) -> None:
        pass

    def update(self, t, T_world_base, camera, traversability, confidence, depth=None) -> None:
        p = self.params
        x, y = T_world_base.translation[:2]
        pose = (float(x), float(y), 0.0)
        if self.fusion is None:
            self.fusion = self._make(pose)
        self._follow(pose)
        self.fusion.decay(t, self.decay_s)
        T = (T_world_base @ camera.T_base_camera).matrix
        points, flat, rng = project(T, intrinsics(camera), traversability.shape, p.stride, depth)
        near = rng <= p.max_range
        self.fusion.add(points[near, :2], traversability.reshape(-1)[flat[near]], confidence.reshape(-1)[flat[near]])

    def map(self, t, pose) -> GridMap:
        if self.fusion is None:
            self.fusion = self._make(pose)
        self._follow(pose)
        self.fusion.decay(t, self.decay_s)
        return self.fusion.grid(t, self.params.min_weight, self.params.full_weight)

    def state_dict(self) -> dict:
        return {} if self.fusion is None else self.fusion.state()

    def load_state_dict(self, state: dict) -> None:
        if state:
            self.fusion = _Fusion(1, 1, self.params.resolution, np.zeros(2))
            self.fusion.load(state)


class LocalGrid(_GridMapper):
    """A robot-centric window (12 x 12 m, 0.1 m cells) that moves with the robot; what it has not seen for a while fades to unknown."""

    name = "local_grid"

    class Params(_GridParams):
        size: float = Field(12.0, gt=0, le=500, description="side of the square window around the robot, m")
        decay: float | None = Field(30.0, gt=0, description="s for a cell's weight to fall to 1/e; null: no decay")

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.decay_s = self.params.decay

    def _cells(self) -> int:
        return max(1, int(round(self.params.size / self.params.resolution)))

    def _origin(self, pose) -> np.ndarray:
        res, n = self.params.resolution, self._cells()
        return (np.floor(np.array(pose[:2]) / res) - n // 2) * res  # whole cells: the window moves without resampling

    def _make(self, pose) -> _Fusion:
        n = self._cells()
        return _Fusion(n, n, self.params.resolution, self._origin(pose))

    def _follow(self, pose) -> None:
        assert self.fusion is not None
        self.fusion.shift_to(self._origin(pose))


class GlobalGrid(_GridMapper):
    """One fixed grid for the whole mission (default 100 x 100 m around where mapping began), for planning to far goals."""

    name = "global_grid"

    class Params(_GridParams):
        size: float = Field(100.0, gt=0, le=5000, description="side of the square grid, centred where mapping began, m")
        decay: float | None = Field(None, gt=0, description="s for a cell's weight to fall to 1/e; null: no decay")

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.decay_s = self.params.decay

    def _make(self, pose) -> _Fusion:
        res = self.params.resolution
        n = max(1, int(round(self.params.size / res)))
        return _Fusion(n, n, res, (np.floor(np.array(pose[:2]) / res) - n // 2) * res)


@hookimpl
def register_mappers(register):
    register(LocalGrid)
    register(GlobalGrid)
