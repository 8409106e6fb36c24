"""Rigid transforms (SE(3)) and camera geometry.

Conventions: ``T_a_b`` maps points expressed in frame b into frame a, so
``T_world_camera = T_world_base @ T_base_camera``. Quaternions are Hamilton, ordered
(x, y, z, w) as in ROS and in the recording format.
"""

from __future__ import annotations

from dataclasses import dataclass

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
