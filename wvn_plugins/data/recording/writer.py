"""The recording writer (docs/recordings.md): the same layout as the reader reads, written incrementally.

The simulator and the bag converter use it; what it writes reads back unchanged.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np
import yaml
from PIL import Image

from ...core.errors import RecordingError
from ...core.types import CameraInfo, RobotInfo, RobotState
from .schema import IMAGE_SUFFIXES, INDEX_COLUMNS, STATE_COLUMNS, parse_recording_yaml, recording_yaml


class RecordingWriter:
    """Writes a recording folder incrementally; use as a context manager or call close().

    ``RecordingWriter(path, robot=RobotInfo(...), cameras=[CameraInfo(...)], extra_columns=("wz",))``
    then `add_state`, `add_frame` and `add_label` in time order per stream.
    """

    def __init__(self, path: str | Path, *, robot: RobotInfo, cameras: Iterable[CameraInfo],
                 extra_columns: Sequence[str] = ()):
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise RecordingError(f"{self.path} exists and is not an empty folder; choose a new output folder")
        self.cameras = {camera.name: camera for camera in cameras}
        if not self.cameras:
            raise RecordingError(f"{self.path}: a recording needs at least one camera")
        self.extra_columns = tuple(extra_columns)
        if set(self.extra_columns) & set(STATE_COLUMNS) or len(set(self.extra_columns)) != len(self.extra_columns):
            raise RecordingError(f"extra_columns {list(self.extra_columns)} repeat a column of {STATE_COLUMNS}")
        meta = recording_yaml(robot, self.cameras.values())
        parse_recording_yaml(meta, self.path / "recording.yaml")  # the writer never writes what the reader refuses
        self.path.mkdir(parents=True, exist_ok=True)
        (self.path / "recording.yaml").write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=None))
        self._states = _CsvFile(self.path / "states.csv", STATE_COLUMNS + self.extra_columns)
        self._images: dict[str, _CsvFile] = {}
        self._labels: dict[str, _CsvFile] = {}
        self._stems: dict[str, dict[float, str]] = {name: {} for name in self.cameras}

    def add_state(self, state: RobotState) -> None:
        if state.T_world_base is None or state.v is None or state.cmd is None:
            raise RecordingError(f"{self._states.path}: state at t = {state.t} lacks a pose, v or cmd; all are required")
        if set(state.extra) != set(self.extra_columns):
            raise RecordingError(
                f"{self._states.path}: state at t = {state.t} has extra values {sorted(state.extra)}; "
                f"expected exactly {list(self.extra_columns)}"
            )
        self._states.write(state.t, [*state.T_world_base.to_list(), *state.v, *state.cmd,
                                     *(state.extra[c] for c in self.extra_columns)])

    def add_frame(self, camera: str, t: float, image: np.ndarray | bytes) -> Path:
        """An RGB uint8 image (written as PNG) or an encoded PNG/JPEG (written as is)."""
        info = self._camera(camera)
        stem = f"{len(self._stems[camera]):06d}"
        if isinstance(image, (bytes, bytearray, memoryview)):
            data = bytes(image)
            try:
                with Image.open(io.BytesIO(data)) as decoded:
                    fmt, size = decoded.format, decoded.size
            except Exception as exc:  # whatever Pillow raises, the bytes are what is wrong
                raise RecordingError(f"frame of camera '{camera}' at t = {t}: not a PNG or JPEG ({exc})") from None
            if fmt not in IMAGE_SUFFIXES or size != (info.width, info.height):
                raise RecordingError(
                    f"frame of camera '{camera}' at t = {t} is a {fmt} of {size[0]}x{size[1]}; "
                    f"expected a PNG or JPEG of {info.width}x{info.height}"
                )
            suffix = IMAGE_SUFFIXES[fmt]
        else:
            if image.dtype != np.uint8 or image.shape != (info.height, info.width, 3):
                raise RecordingError(
                    f"frame of camera '{camera}' at t = {t}: {image.dtype} array of shape {image.shape}; "
                    f"expected uint8 of shape ({info.height}, {info.width}, 3), RGB"
                )
            data, suffix = _png(cv2.cvtColor(image, cv2.COLOR_RGB2BGR)), ".png"
        stream = self._stream(self._images, "images", camera)
        stream.write(t, [stem + suffix])
        (stream.path.parent / (stem + suffix)).write_bytes(data)
        self._stems[camera][float(t)] = stem
        return stream.path.parent / (stem + suffix)

    def add_label(self, camera: str, t: float, label: np.ndarray) -> Path:
        """A ground-truth label (H x W uint8: 255 traversable, 0 untraversable, other = ignore) of the frame at t."""
        info = self._camera(camera)
        stem = self._stems[camera].get(float(t))
        if stem is None:
            raise RecordingError(f"label of camera '{camera}' at t = {t}: no frame was added at that time")
        if label.dtype != np.uint8 or label.shape != (info.height, info.width):
            raise RecordingError(
                f"label of camera '{camera}' at t = {t}: {label.dtype} array of shape {label.shape}; "
                f"expected uint8 of shape ({info.height}, {info.width})"
            )
        stream = self._stream(self._labels, "labels", camera)
        stream.write(t, [stem + ".png"])
        (stream.path.parent / (stem + ".png")).write_bytes(_png(label))
        return stream.path.parent / (stem + ".png")

    def close(self) -> None:
        for stream in [self._states, *self._images.values(), *self._labels.values()]:
            stream.close()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _camera(self, camera: str) -> CameraInfo:
        if camera not in self.cameras:
            raise RecordingError(f"{self.path}: no camera '{camera}'; cameras: {', '.join(self.cameras)}")
        return self.cameras[camera]

    def _stream(self, streams: dict[str, _CsvFile], kind: str, camera: str) -> _CsvFile:
        if camera not in streams:
            folder = self.path / kind / camera
            folder.mkdir(parents=True, exist_ok=True)
            streams[camera] = _CsvFile(folder / "index.csv", INDEX_COLUMNS)
        return streams[camera]


class _CsvFile:
    """One CSV written row by row; rows must come in time order (first column t)."""

    def __init__(self, path: Path, header: Sequence[str]):
        self.path, self.last = path, -math.inf
        path.parent.mkdir(parents=True, exist_ok=True)
        self._handle = path.open("w", newline="", encoding="utf-8")
        self._writer = csv.writer(self._handle, lineterminator="\n")
        self._writer.writerow(header)

    def write(self, t: float, values: Sequence) -> None:
        t = float(t)
        if not math.isfinite(t) or t < self.last:
            raise RecordingError(f"{self.path}: t = {t!r} after t = {self.last!r}; rows must be in time order")
        self.last = t
        self._writer.writerow([repr(t), *(v if isinstance(v, str) else repr(float(v)) for v in values)])

    def close(self) -> None:
        self._handle.close()


def _png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise RecordingError(f"cannot encode an image of shape {image.shape} as PNG")
    return data.tobytes()

