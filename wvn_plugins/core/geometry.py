"""Rigid transforms (SE(3)) and camera geometry.

Conventions: ``T_a_b`` maps points expressed in frame b into frame a, so
``T_world_camera = T_world_base @ T_base_camera``. Quaternions are Hamilton, ordered
(x, y, z, w) as in ROS and in the recording format.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .errors import InputError


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform stored as a 4x4 homogeneous matrix (float64)."""

    matrix: np.ndarray

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.eye(4))

    @classmethod
    def from_xyz_quat(cls, xyz, quat_xyzw, *, what: str = "pose") -> Pose:
        """Build from a position and a quaternion (x, y, z, w); the quaternion is normalised.

        `what` names the value in error messages (e.g. "states.csv row 12").
        """
        xyz = np.asarray(xyz, dtype=np.float64).reshape(3)
        q = np.asarray(quat_xyzw, dtype=np.float64).reshape(4)
        if not (np.all(np.isfinite(xyz)) and np.all(np.isfinite(q))):
            raise InputError(
                f"{what}: position {xyz.tolist()} / quaternion {q.tolist()} is not finite; "
                "expected finite numbers"
            )
        with np.errstate(over="ignore"):
            norm = float(np.linalg.norm(q))
        if not np.isfinite(norm):  # entries of 1e154 or more overflow the sum of squares: scale first
            q = q / np.abs(q).max()
            norm = float(np.linalg.norm(q))
        if norm < 1e-9:
            raise InputError(
                f"{what}: quaternion (qx, qy, qz, qw) = {q.tolist()} has zero norm; "
                "expected a rotation, e.g. [0, 0, 0, 1] for none"
            )
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(q / norm).as_matrix()
        m[:3, 3] = xyz
        return cls(m)

    @classmethod
    def from_list(cls, values, *, what: str = "pose") -> Pose:
        """From ``[x, y, z, qx, qy, qz, qw]``, the layout of ``T_base_camera``."""
        values = list(values)
        if len(values) != 7:
            raise InputError(
                f"{what}: got {len(values)} numbers {values}; expected 7: [x, y, z, qx, qy, qz, qw]"
            )
        return cls.from_xyz_quat(values[:3], values[3:], what=what)

    def to_list(self) -> list[float]:
        """``[x, y, z, qx, qy, qz, qw]``."""
        q = Rotation.from_matrix(self.rotation).as_quat()
        return [*map(float, self.translation), *map(float, q)]

    @property
    def rotation(self) -> np.ndarray:
        return self.matrix[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.matrix[:3, 3]

    def __matmul__(self, other: Pose) -> Pose:
        return Pose(self.matrix @ other.matrix)

    def inverse(self) -> Pose:
        m = np.eye(4)
        m[:3, :3] = self.rotation.T
        m[:3, 3] = -self.rotation.T @ self.translation
        return Pose(m)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform an (N, 3) array of points."""
        return np.asarray(points) @ self.rotation.T + self.translation

    def __repr__(self) -> str:
        x, y, z, *q = self.to_list()
        return f"Pose(xyz=({x:.3f}, {y:.3f}, {z:.3f}), q=({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f}))"


# --- pinhole cameras -----------------------------------------------------------------
#
# Pixel-centre convention: pixel (i, j) covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5] in
# image coordinates (u, v), so its centre sits at integer (u, v) = (j, i), as in OpenCV.


def check_intrinsics(K, *, what: str = "K") -> np.ndarray:
    """Return `K` as a float64 3x3 pinhole matrix, or raise `InputError` saying what is wrong.

    Expected ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with fx, fy > 0 (s, the skew, is
    usually 0). `what` names the value in messages (e.g. "recording.yaml cameras.front.K").
    """
    K = np.asarray(K, dtype=np.float64)
    if K.size != 9:
        raise InputError(f"{what}: got {K.size} numbers; expected 9, row-major [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise InputError(f"{what} = {K.ravel().tolist()} is not finite; expected [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
    if not (K[1, 0] == K[2, 0] == K[2, 1] == 0 and K[2, 2] == 1):
        raise InputError(
            f"{what} = {K.ravel().tolist()}: the bottom rows must read [0, fy, cy, 0, 0, 1]; "
            "expected a pinhole matrix [fx, 0, cx, 0, fy, cy, 0, 0, 1]"
        )
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InputError(
            f"{what} = {K.ravel().tolist()}: fx = {K[0, 0]} and fy = {K[1, 1]} must both be > 0 "
            "(a zero focal length makes K singular)"
        )
    return K


def rescale_intrinsics(K, src_shape: tuple[int, int], dst_shape: tuple[int, int]) -> np.ndarray:
    """Intrinsics of an image of shape (height, width) `src_shape` resized to `dst_shape`.

    Each axis scales on its own (non-square resizes change fx and fy differently). With
    pixel centres at integers, a point at u maps to (u + 0.5) * sx - 0.5, as cv2.resize does,
    so the principal point moves by that rule and not by a plain multiplication.
    """
    K = check_intrinsics(K)
    (h, w), (h2, w2) = src_shape, dst_shape
    if min(h, w, h2, w2) <= 0:
        raise InputError(f"image shapes {src_shape} -> {dst_shape}: every side must be > 0 pixels")
    sx, sy = w2 / w, h2 / h
    out = K.copy()
    out[0, :2] *= sx  # fx and the skew
    out[1, 1] *= sy
    out[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    out[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    return out


def clip_near(points_camera: np.ndarray, near: float) -> np.ndarray:
    """Clip a closed polygon (M x 3, camera frame, z forward) to the half-space z >= near.

    One Sutherland-Hodgman pass: vertices in front stay, each edge that crosses the plane
    adds its crossing point. Returns the clipped polygon (possibly with 0 vertices).
    """
    p = np.asarray(points_camera, dtype=np.float64)
    inside_p = p[:, 2] >= near
    if inside_p.all():
        return p
    q = np.roll(p, -1, axis=0)  # the next vertex of each edge
    inside_q = np.roll(inside_p, -1)
    out = []
    for a, b, a_in, b_in in zip(p, q, inside_p, inside_q):
        if a_in:
            out.append(a)
        if a_in != b_in:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
    return np.array(out).reshape(-1, 3)


@dataclass(frozen=True, eq=False)
class PinholeCamera:
    """A camera of a known pose: intrinsics `K` for images of `shape` (height, width)."""

    K: np.ndarray
    shape: tuple[int, int]
    T_world_camera: Pose
    _T_camera_world: Pose = field(init=False, repr=False)  # the inverse, computed once

    def __post_init__(self):
        object.__setattr__(self, "K", check_intrinsics(self.K))
        object.__setattr__(self, "_T_camera_world", self.T_world_camera.inverse())

    def resized(self, shape: tuple[int, int]) -> PinholeCamera:
        """The same camera seeing its image resized to `shape` (height, width)."""
        height, width = shape  # also a torch.Size or a list
        return PinholeCamera(rescale_intrinsics(self.K, self.shape, shape), (height, width), self.T_world_camera)

    def to_camera(self, points_world: np.ndarray) -> np.ndarray:
        return self._T_camera_world.apply(points_world)

    def project(self, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> (N, 2) pixel coordinates (u, v) and (N,) depths z.

        Points with z <= 0 are behind the camera: their (u, v) mean nothing, check the depth.
        """
        pc = self.to_camera(points_world)
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc @ self.K.T)[:, :2] / z[:, None]
        return uv, z

    def project_polygon(self, polygon_world: np.ndarray, near: float = 0.05) -> np.ndarray | None:
        """Project a closed world polygon (M x 3) after clipping it at `near` metres in front.

        Returns the (P, 2) pixel polygon, or None when no part of it is `near` in front of
        the camera. The result may still lie outside the image: rasterising clips it.
        """
        clipped = clip_near(self.to_camera(polygon_world), near)
        if len(clipped) < 3:
            return None
        return (clipped @ self.K.T)[:, :2] / clipped[:, 2:3]


def interpolate_pose(a: Pose, b: Pose, w: float) -> Pose:
    """The pose a fraction `w` in [0, 1] of the way from `a` to `b` (linear position, slerp rotation)."""
    relative = Rotation.from_matrix(a.rotation.T @ b.rotation).as_rotvec()
    m = np.eye(4)
    m[:3, :3] = a.rotation @ Rotation.from_rotvec(w * relative).as_matrix()
    m[:3, 3] = (1 - w) * a.translation + w * b.translation
    return Pose(m)


class PoseTrack:
    """Recent base poses by time, to give each camera frame the pose at its own instant.

    Odometry is much faster than cameras, so a frame's pose is interpolated between the
    two odometry samples around it. A frame in a gap longer than `max_gap` seconds gets
    no pose (the caller skips it): extrapolating over a gap would place it anywhere.
    """

    def __init__(self, max_gap: float = 0.5, keep: float = 5.0):
        self.max_gap = max_gap
        self.keep = keep  # seconds of history kept
        self.times: list[float] = []
        self.poses: list[Pose] = []

    def add(self, t: float, pose: Pose) -> None:
        self.times.append(t)
        self.poses.append(pose)
        if self.times[0] < t - self.keep and len(self.times) > 2:
            cut = int(np.searchsorted(self.times, t - self.keep))
            del self.times[: max(0, min(cut, len(self.times) - 2))]
            del self.poses[: max(0, min(cut, len(self.poses) - 2))]

    @property
    def latest(self) -> float | None:
        return self.times[-1] if self.times else None

    def at(self, t: float) -> Pose | None:
        """The pose at time t, or None if t is not between two samples at most `max_gap` apart."""
        i = int(np.searchsorted(self.times, t))
        if i < len(self.times) and self.times[i] == t:
            return self.poses[i]
        if i == 0 or i == len(self.times):
            return None
        t0, t1 = self.times[i - 1], self.times[i]
        if t1 - t0 > self.max_gap:
            return None
        return interpolate_pose(self.poses[i - 1], self.poses[i], (t - t0) / (t1 - t0))

    def state_dict(self) -> dict:
        import torch  # checkpoints hold tensors, never numpy arrays (weights_only loading)

        matrices = np.stack([p.matrix for p in self.poses]) if self.poses else np.zeros((0, 4, 4))
        return {"times": list(self.times), "poses": torch.from_numpy(matrices)}

    def load_state_dict(self, state: dict) -> None:
        self.times = [float(t) for t in state["times"]]
        self.poses = [Pose(m) for m in state["poses"].numpy()]
