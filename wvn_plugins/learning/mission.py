"""The mission graph: what online training learns from, and how footprints label it (SPEC section 3).

A node is one camera frame after feature extraction: camera, pose, intrinsics at the
segment map's resolution, the (resized) image, segment map M, per-segment embeddings
f_n, the supervision image S (NaN = not painted) and per-segment labels tau_n.
Footprints from the supervision graph are projected into every node in range and
rasterised into S (where footprints overlap the lower tau wins); tau_n is the mean of S
over segment n's painted pixels, 0 where none is painted. Labels update incrementally
per footprint: the backbone never runs again.
"""

from __future__ import annotations

import bisect
import math
import zlib
from collections import deque
from dataclasses import dataclass
from typing import Iterable, overload

import numpy as np
import torch
from skimage.draw import polygon as fill_polygon

from ..config import MissionConfig
from ..core.errors import InputError
from ..core.geometry import PinholeCamera, Pose
from .supervision import Footprint
from ..core.types import CameraInfo, Segments


@dataclass(frozen=True)
class Packed:
    """A numpy array held zlib-compressed: a SLIC map shrinks ~13x, a painted S ~100x."""

    data: bytes
    dtype: str
    shape: tuple[int, ...]

    @classmethod
    def of(cls, array: np.ndarray) -> Packed:
        return cls(zlib.compress(np.ascontiguousarray(array).tobytes(), 1), array.dtype.str, array.shape)

    def unpack(self) -> np.ndarray:
        return np.frombuffer(zlib.decompress(self.data), self.dtype).reshape(self.shape).copy()

    def to_state(self) -> dict:
        return {"zlib": torch.frombuffer(bytearray(self.data), dtype=torch.uint8), "dtype": self.dtype, "shape": list(self.shape)}

    @classmethod
    def from_state(cls, state: dict) -> Packed:
        return cls(state["zlib"].numpy().tobytes(), state["dtype"], tuple(state["shape"]))


@overload
def _unpacked(array: np.ndarray | Packed) -> np.ndarray: ...
@overload
def _unpacked(array: None) -> None: ...
def _unpacked(array: np.ndarray | Packed | None) -> np.ndarray | None:
    return array.unpack() if isinstance(array, Packed) else array


class MissionNode:
    """One frame of the mission: features and segments for good, the image for a while.

    `embeddings` (N x E, float32, CPU) and `labels` (N, float32) are what the trainer
    reads; `valid` is True once some label is > 0. `segments` (H x W, int16, -1 = none)
    and `supervision` (H x W float32, NaN = not painted; allocated at the first paint)
    are stored compressed once the image is released.
    """

    def __init__(self, node_id: int, t: float, camera: str, pinhole: PinholeCamera, image, segments, embeddings,
                 base_position: np.ndarray | None = None):
        self.id, self.t, self.camera, self.pinhole = node_id, t, camera, pinhole
        # where the base was (mission.spacing: base, reprojection_from: newest_node); the camera's without it
        self.base_position = pinhole.T_world_camera.translation.copy() if base_position is None \
            else np.asarray(base_position, dtype=np.float64).copy()
        self.image: np.ndarray | None = image
        self.embeddings: torch.Tensor = embeddings
        self._segments: np.ndarray | Packed = segments
        self._supervision: np.ndarray | Packed | None = None
        n = embeddings.shape[0]
        self._sum = np.zeros(n)  # sum of S over each segment's painted pixels
        self._count = np.zeros(n, dtype=np.int64)  # painted pixels per segment
        self.labels = torch.zeros(n, dtype=torch.float32)
        self.valid = False

    @property
    def segments(self) -> np.ndarray:
        return _unpacked(self._segments)

    @property
    def supervision(self) -> np.ndarray:
        s = _unpacked(self._supervision)
        return np.full(self.pinhole.shape, np.nan, np.float32) if s is None else s

    @property
    def packed(self) -> bool:
        return isinstance(self._segments, Packed)

    @property
    def painted_label(self) -> float:
        """The mean label of the segments a footprint painted; NaN while none is (what a viewer colours)."""
        painted = self._count > 0
        return float(self.labels.numpy()[painted].mean()) if painted.any() else math.nan

    def release_image(self) -> None:
        """Free the image and compress the maps: features, segments and labels stay."""
        self.image = None
        if not isinstance(self._segments, Packed):
            self._segments = Packed.of(self._segments)
            if isinstance(self._supervision, np.ndarray):
                self._supervision = Packed.of(self._supervision)

    def paint(self, footprint: Footprint, near: float) -> bool:
        """Rasterise a footprint into S (lower tau wins) and update the labels; True if S changed."""
        polygon = self.pinhole.project_polygon(footprint.polygon, near)
        if polygon is None:
            return False  # behind the camera
        # pixels whose centre lies inside (cv2.fillPoly would also take those its edges touch)
        rows, cols = fill_polygon(polygon[:, 1], polygon[:, 0], self.pinhole.shape)
        if rows.size == 0:
            return False  # outside the image
        S, tau = self.supervision, np.float32(footprint.tau)  # the sums see exactly what S holds
        old = S[rows, cols]
        lower = ~(old <= tau)  # unpainted (NaN) or painted with a higher tau
        if not lower.any():
            return False
        rows, cols, old = rows[lower], cols[lower], old[lower]
        S[rows, cols] = tau
        segments = self.segments
        ids = segments[rows, cols]
        inside = ids >= 0
        ids, old = ids[inside], old[inside]
        n = len(self._sum)
        self._count += np.bincount(ids[np.isnan(old)], minlength=n)
        self._sum += np.bincount(ids, weights=tau - np.nan_to_num(old).astype(np.float64), minlength=n)
        self._supervision = Packed.of(S) if self.packed else S
        self._update_labels()
        return True

    def _update_labels(self) -> None:
        labels = np.divide(self._sum, self._count, out=np.zeros_like(self._sum), where=self._count > 0)
        self.labels = torch.from_numpy(labels.astype(np.float32))
        self.valid = bool((labels > 0).any())

    @property
    def nbytes(self) -> int:
        """Bytes held by this node's arrays and tensors (the image too, while kept)."""
        arrays = [self._segments, self._supervision, self.image, self._sum, self._count, self.pinhole.K]
        size = sum(len(a.data) if isinstance(a, Packed) else a.nbytes for a in arrays if a is not None)
        tensors = (self.embeddings, self.labels)
        return size + sum(t.element_size() * t.nelement() for t in tensors) + self.pinhole.T_world_camera.matrix.nbytes

    def state_dict(self) -> dict:
        pack = lambda a: (a if isinstance(a, Packed) else Packed.of(a)).to_state()  # noqa: E731
        return {
            "t": self.t,
            "camera": self.camera,
            "shape": list(self.pinhole.shape),
            "K": torch.from_numpy(self.pinhole.K.copy()),
            "T_world_camera": torch.from_numpy(self.pinhole.T_world_camera.matrix.copy()),
            "base_position": torch.from_numpy(self.base_position.copy()),
            "image": None if self.image is None else torch.from_numpy(self.image.copy()),
            "segments": pack(self._segments),
            "supervision": None if self._supervision is None else pack(self._supervision),
            "embeddings": self.embeddings.clone(),
            "sum": torch.from_numpy(self._sum.copy()),
            "count": torch.from_numpy(self._count.copy()),
        }

    @classmethod
    def from_state_dict(cls, node_id: int, state: dict) -> MissionNode:
        pinhole = PinholeCamera(state["K"].numpy(), tuple(state["shape"]), Pose(state["T_world_camera"].numpy()))
        image = None if state["image"] is None else state["image"].numpy()
        segments = Packed.from_state(state["segments"])
        base = state.get("base_position")  # absent in checkpoints of 0.1
        node = cls(node_id, float(state["t"]), state["camera"], pinhole, image, segments, state["embeddings"],
                   None if base is None else base.numpy())
        if image is not None:
            node._segments = segments.unpack()
        if state["supervision"] is not None:
            supervision = Packed.from_state(state["supervision"])
            node._supervision = supervision if node.packed else supervision.unpack()
        node._sum, node._count = state["sum"].numpy().copy(), state["count"].numpy().copy()
        node._update_labels()
        return node


class GridIndex:
    """Points hashed into cubic cells of side `cell`: a ball query of radius <= cell reads 27 cells.

    Its cost depends on how many points lie near the query, not on how many there are.
    """

    def __init__(self, cell: float):
        self.cell = float(cell)
        self._cells: dict[tuple[int, int, int], list[int]] = {}
        self._xyz = np.empty((0, 3))
        self._n = 0

    def _key(self, point: np.ndarray) -> tuple[int, int, int]:
        x, y, z = np.floor(point / self.cell)
        return int(x), int(y), int(z)

    def add(self, point: np.ndarray) -> int:
        """Index a point; returns its id (0, 1, 2, ... in order of addition)."""
        if self._n == len(self._xyz):  # grow by doubling: amortised O(1)
            self._xyz = np.vstack([self._xyz, np.empty((max(self._n, 64), 3))])
        self._xyz[self._n] = point
        self._cells.setdefault(self._key(point), []).append(self._n)
        self._n += 1
        return self._n - 1

    def query(self, point: np.ndarray, radius: float) -> list[int]:
        """Ids of the points within `radius` (<= cell) of `point`, in increasing order."""
        kx, ky, kz = self._key(point)
        ids = [i for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
               for i in self._cells.get((kx + dx, ky + dy, kz + dz), ())]
        if not ids:
            return []
        found = np.sort(np.array(ids))
        near = np.linalg.norm(self._xyz[found] - point, axis=1) <= radius
        return found[near].tolist()


class MissionGraph:
    """All mission nodes, a spatial index over their camera positions, and the valid ones.

    A frame becomes a node when its camera moved at least `d_mis` from that camera's
    previous node (``spacing: camera``: per camera, so cameras mounted apart do not add
    each other's frames), or when the base moved `d_mis` from the previous node of any
    camera (``spacing: base``, the release's one graph for all cameras).
    ``reprojection_from: footprint`` projects a footprint into every node whose camera
    lies within `reprojection_range` of the footprint's centre and sees it (clipped at
    `near` metres). ``newest_node`` (release) projects it into the nodes within
    `reprojection_range` of the newest node, measured along the graph (the summed base
    distances between consecutive nodes), the newest itself excluded; a new node then
    gets no footprint until a newer node is added.
    """

    def __init__(self, config: MissionConfig, near: float = 0.05):
        self.config = config
        self.near = float(near)
        self.nodes: list[MissionNode] = []
        self._index = GridIndex(config.reprojection_range)
        self._last: dict[str, np.ndarray] = {}  # camera (or "" with spacing: base) -> position of its newest node
        self._along: list[float] = []  # distance along the graph from the first node to each node
        self._valid: dict[int, None] = {}  # ids of the valid nodes, as an ordered set
        # ids whose maps are not compressed yet (and whose image, if any, is kept), oldest first
        self._unpacked: deque[int] = deque()

    def __len__(self) -> int:
        return len(self.nodes)

    @property
    def valid_ids(self) -> list[int]:
        return list(self._valid)

    def valid_nodes(self) -> list[MissionNode]:
        """The nodes with at least one label > 0: `.embeddings` (N x E), `.labels` (N)."""
        return [self.nodes[i] for i in self._valid]

    def add(
        self,
        t: float,
        camera: CameraInfo,
        T_world_base: Pose,
        image: np.ndarray | None,
        segments: Segments,
        track: Iterable[Footprint] = (),
    ) -> MissionNode | None:
        """Add a frame after feature extraction; None when its camera has not moved `d_mis`.

        `image` is the resized image the segments belong to (H x W x 3 uint8, or None);
        intrinsics are rescaled from the camera's native size to the segment map's.
        `track` (the supervision graph's current footprints) is painted into the new node
        (with ``reprojection_from: footprint``; the release's ``newest_node`` paints none).
        """
        T_world_camera = T_world_base @ camera.T_base_camera
        position = T_world_camera.translation
        spaced, key = (T_world_base.translation, "") if self.config.spacing == "base" else (position, camera.name)
        last = self._last.get(key)
        if last is not None and np.linalg.norm(spaced - last) < self.config.d_mis:
            return None
        seg_map, embeddings = self._check(t, camera, image, segments)
        pinhole = PinholeCamera(camera.K, (camera.height, camera.width), T_world_camera).resized(seg_map.shape)
        node = MissionNode(len(self.nodes), float(t), camera.name, pinhole, image, seg_map, embeddings,
                           T_world_base.translation)
        self._append(node, key, spaced)
        if self.config.reprojection_from == "footprint":
            for footprint in track:
                node.paint(footprint, self.near)
        self._update_valid(node)
        self.release_images(t)
        return node

    def reproject(self, footprint: Footprint) -> int:
        """Paint a new footprint into every node in range; returns how many nodes changed."""
        changed = 0
        for i in self._in_reach(footprint):
            node = self.nodes[i]
            if node.paint(footprint, self.near):
                changed += 1
                self._update_valid(node)
        return changed

    def _in_reach(self, footprint: Footprint) -> list[int]:
        if self.config.reprojection_from == "footprint":
            return self._index.query(footprint.centre, self.config.reprojection_range)
        newest = len(self._along) - 1
        if newest < 1:
            return []
        return list(range(bisect.bisect_left(self._along, self._along[newest] - self.config.reprojection_range), newest))

    def _append(self, node: MissionNode, key: str, spaced: np.ndarray) -> None:
        if self.nodes:
            step = float(np.linalg.norm(node.base_position - self.nodes[-1].base_position))
            self._along.append(self._along[-1] + step)
        else:
            self._along.append(0.0)
        self._index.add(node.pinhole.T_world_camera.translation)
        self.nodes.append(node)
        self._last[key] = np.array(spaced, dtype=np.float64)
        if not node.packed:  # with an image or without (live sends none): its maps are compressed with age
            self._unpacked.append(node.id)

    def nodes_in_range(self, point: np.ndarray) -> list[int]:
        """Ids of the nodes whose camera is within `reprojection_range` of `point`."""
        return self._index.query(np.asarray(point, dtype=np.float64), self.config.reprojection_range)

    def release_images(self, now: float) -> None:
        """Free the images of nodes older than `image_max_age` seconds at time `now` and compress their maps."""
        max_age = self.config.image_max_age
        while max_age is not None and self._unpacked and now - self.nodes[self._unpacked[0]].t > max_age:
            self.nodes[self._unpacked.popleft()].release_image()

    def _update_valid(self, node: MissionNode) -> None:
        if node.valid:
            self._valid[node.id] = None
        else:
            self._valid.pop(node.id, None)

    @staticmethod
    def _check(t, camera: CameraInfo, image, segments: Segments) -> tuple[np.ndarray, torch.Tensor]:
        """The segment map as int16 and the embeddings as CPU float32, or an `InputError`."""
        where = f"mission graph, camera '{camera.name}' frame at t = {t} s"
        seg_map = segments.map.detach().cpu().numpy()
        embeddings = segments.embeddings.detach().to("cpu", torch.float32)
        n = embeddings.shape[0] if embeddings.ndim == 2 else -1
        if seg_map.ndim != 2 or n < 0:
            raise InputError(
                f"{where}: segment map of shape {tuple(seg_map.shape)} and embeddings of shape "
                f"{tuple(embeddings.shape)}; expected H x W ids and N x E embeddings"
            )
        if seg_map.size and (seg_map.min() < -1 or seg_map.max() >= n):
            raise InputError(
                f"{where}: segment ids span {seg_map.min()}..{seg_map.max()} but there are {n} embeddings; "
                f"expected ids 0..{n - 1} (-1 = no segment)"
            )
        if n >= 2**15:
            raise InputError(f"{where}: {n} segments; at most {2**15 - 1} are supported")
        if image is not None and tuple(np.shape(image)) != (*seg_map.shape, 3):
            raise InputError(
                f"{where}: image of shape {tuple(np.shape(image))} but segment map of shape "
                f"{tuple(seg_map.shape)}; expected the resized image the segments belong to, H x W x 3"
            )
        if not torch.isfinite(embeddings).all():
            raise InputError(f"{where}: the segment embeddings contain NaN or infinite values")
        return seg_map.astype(np.int16), embeddings

    def state_dict(self) -> dict:
        """The whole graph as tensors, lists and python scalars: torch.load(weights_only=True) reads it."""
        return {"version": 1, "nodes": [node.state_dict() for node in self.nodes]}

    @classmethod
    def from_state_dict(cls, state: dict, config: MissionConfig, near: float = 0.05) -> MissionGraph:
        graph = cls(config, near)
        for i, node_state in enumerate(state["nodes"]):
            node = MissionNode.from_state_dict(i, node_state)
            if config.spacing == "base":
                graph._append(node, "", node.base_position)
            else:
                graph._append(node, node.camera, node.pinhole.T_world_camera.translation)
            graph._update_valid(node)
        return graph
