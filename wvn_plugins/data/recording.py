"""Recordings (SPEC section 5): a validating, streaming reader and an incremental writer.

`Recording(path)` checks the whole folder when it opens (recording.yaml, every index
row, every image header, every states.csv row) without decoding images, then streams:
`states()`, `frames(camera)` and the merged, time-ordered `events()` read row by row.
Images decode while streaming; a file that fails to decode raises `RecordingError`, or
goes to an `on_error` callback so that a runtime can skip and count it.

`RecordingWriter` writes the same layout incrementally; the simulator and the bag
converter use it, and what it writes reads back unchanged.
"""

from __future__ import annotations

import csv
import heapq
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

import cv2
import numpy as np
import yaml
from PIL import Image

from ..core.errors import InputError, RecordingError
from ..core.geometry import Pose, check_intrinsics
from ..core.types import CameraInfo, Frame, RobotInfo, RobotState

VERSION = 1
STATE_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw", "vx", "vy", "cmd_vx", "cmd_vy")
VELOCITY_COLUMNS = {"vx", "vy", "cmd_vx", "cmd_vy"}
INDEX_COLUMNS = ("t", "file")
IMAGE_SUFFIXES = {"PNG": ".png", "JPEG": ".jpg"}
LABEL_TRAVERSABLE, LABEL_UNTRAVERSABLE, LABEL_IGNORE = 255, 0, 127
ROBOT_KEYS = {"footprint_width", "footprint_length", "base_height"}
CAMERA_KEYS = {"width", "height", "K", "T_base_camera", "use_for_training", "weight"}
LABEL_TIME_TOLERANCE = 1e-6  # seconds: a label belongs to the frame at the same time


@dataclass(frozen=True)
class _Index:
    """One images/ or labels/ index.csv, validated: times and files (absolute paths), row lines."""

    path: Path
    times: np.ndarray
    files: list[Path]
    lines: list[int]


class Recording:
    """A recording folder, validated on open and streamed on demand."""

    def __init__(self, path: str | Path, *, lenient: bool = False):
        """`lenient`: a bad index row or states.csv row is recorded in `problems` and skipped
        instead of failing the open, and non-finite velocities pass through (the score
        skips and counts them). For long runs that must use what can be used."""
        self.path = Path(path)
        self.lenient = lenient
        self.problems: list[RecordingError] = []
        meta_path = self.path / "recording.yaml"
        if not _is(self.path, "dir"):
            raise RecordingError(f"recording '{self.path}' is not a folder; expected a folder holding recording.yaml")
        if not _is(meta_path, "file"):
            raise RecordingError(
                f"{meta_path} is missing; a recording folder holds recording.yaml, states.csv and images/ (SPEC section 5)"
            )
        meta = _load_yaml(meta_path)
        version = meta.get("version")
        if version != VERSION or isinstance(version, bool):
            raise RecordingError(f"{meta_path}: version = {version!r}; expected {VERSION}")
        unknown = set(meta) - {"version", "robot", "cameras"}
        if unknown:
            raise RecordingError(
                f"{meta_path}: unknown key(s) {sorted(unknown, key=repr)}; valid keys: version, robot, cameras")
        self.robot = _robot(meta.get("robot"), meta_path)
        cameras = meta.get("cameras")
        if not isinstance(cameras, dict) or not cameras:
            raise RecordingError(f"{meta_path}: cameras = {cameras!r}; expected a mapping of camera names to cameras")
        self.cameras: dict[str, CameraInfo] = {
            str(name): _camera(str(name), spec, meta_path) for name, spec in cameras.items()
        }
        self._images = {name: self._index("images", cam) for name, cam in self.cameras.items()}
        self._labels = {
            name: self._index("labels", cam)
            for name, cam in self.cameras.items()
            if _is(self.path / "labels" / name, "dir")
        }
        for name, labels in self._labels.items():
            self._check_label_times(name, labels)
        self._states_path = self.path / "states.csv"
        if not _is(self._states_path, "file"):
            raise RecordingError(f"{self._states_path} is missing; expected columns {','.join(STATE_COLUMNS)}")
        self._state_span = [math.inf, -math.inf]
        self.state_count = 0
        for _, values, _ in self._state_rows(report=True):  # validates every row
            self.state_count += 1
            self._state_span = [min(self._state_span[0], values[0]), max(self._state_span[1], values[0])]

    def time_span(self) -> tuple[float, float]:
        """First and last time of any state or frame."""
        times = [t for index in self._images.values() for t in index.times[[0, -1]].tolist() if len(index.times)]
        times += [t for t in self._state_span if math.isfinite(t)]
        return (min(times), max(times)) if times else (0.0, 0.0)

    # --- streams --------------------------------------------------------------------

    def states(self) -> Iterator[RobotState]:
        """Every row of states.csv in time order."""
        for line, values, extra in self._state_rows(report=False):
            try:
                pose = Pose.from_xyz_quat(values[1:4], values[4:8], what=f"{self._states_path} line {line}")
            except InputError as exc:
                raise RecordingError(str(exc)) from None  # _state_rows already checked it
            yield RobotState(t=values[0], T_world_base=pose, v=(values[8], values[9]),
                             cmd=(values[10], values[11]), extra=extra)

    def frames(self, camera: str, on_error: Callable[[RecordingError], None] | None = None) -> Iterator[Frame]:
        """The frames of one camera in time order, decoded to RGB.

        A file that does not decode raises `RecordingError`, or, given `on_error`, is handed
        to it and skipped.
        """
        for ref in self._frame_refs(self._camera_name(camera)):
            frame = self._decode(ref, on_error)
            if frame is not None:
                yield frame

    def events(self, on_error: Callable[[RecordingError], None] | None = None, start: int = 0) -> EventStream:
        """All states and the frames of all cameras merged by time; at equal times states come first.

        `start` skips that many merged events without decoding their images; the stream's
        `position` says how many it has consumed, so a checkpoint can resume exactly there.
        """
        merged: Iterator[RobotState | _FrameRef] = heapq.merge(
            self.states(), *(self._frame_refs(name) for name in self.cameras), key=lambda e: e.t)
        return EventStream(self, merged, on_error, start)

    def _frame_refs(self, camera: str) -> Iterator[_FrameRef]:
        index = self._images[camera]
        for t, file, line in zip(index.times.tolist(), index.files, index.lines):
            yield _FrameRef(t, camera, file, f"{index.path} line {line}")

    def _decode(self, ref: _FrameRef, on_error) -> Frame | None:
        info = self.cameras[ref.camera]
        image = _imread(ref.file, cv2.IMREAD_COLOR)
        if image is None or image.shape[:2] != (info.height, info.width):
            got = "does not decode" if image is None else f"decodes to {image.shape[1]}x{image.shape[0]}"
            error = RecordingError(
                f"{ref.file} (named by {ref.where}) {got}; expected a PNG or JPEG image of {info.width}x{info.height}",
                kind="images", path=ref.file)
            if on_error is None:
                raise error
            on_error(error)
            return None
        return Frame(camera=ref.camera, t=ref.t, image=cv2.cvtColor(image, cv2.COLOR_BGR2RGB), source=str(ref.file))

    def frame_count(self, camera: str) -> int:
        return len(self._images[self._camera_name(camera)].times)

    def has_labels(self, camera: str) -> bool:
        return self._camera_name(camera) in self._labels

    def label_for(self, camera: str, t: float) -> np.ndarray | None:
        """The ground-truth label image (H x W uint8) of the camera's frame at time t, or None."""
        index = self._labels.get(self._camera_name(camera))
        i = None if index is None else _at_time(index.times, t)
        if index is None or i is None:
            return None
        info, file = self.cameras[camera], index.files[i]
        label = _imread(file, cv2.IMREAD_UNCHANGED)
        if label is None or label.dtype != np.uint8 or label.shape != (info.height, info.width):
            got = "does not decode" if label is None else f"decodes to {label.dtype} of shape {label.shape}"
            raise RecordingError(
                f"{file} (named by {index.path} line {index.lines[i]}) {got}; expected an 8-bit single-channel "
                f"PNG of {info.width}x{info.height}"
            )
        return label

    # --- validation -----------------------------------------------------------------

    def _problem(self, kind: str, line: int | None = None) -> Callable[[RecordingError], None]:
        """Where the lenient reader keeps a bad row: in `problems`, with the part of the recording it is in."""
        def keep(error: RecordingError) -> None:
            error.kind = error.kind or kind
            error.line = error.line or line
            self.problems.append(error)
        return keep

    def _camera_name(self, camera: str) -> str:
        if camera not in self.cameras:
            raise RecordingError(f"{self.path}: no camera '{camera}'; cameras: {', '.join(self.cameras)}")
        return camera

    def _index(self, kind: str, camera: CameraInfo) -> _Index:
        folder = self.path / kind / camera.name
        path = folder / "index.csv"
        if not _is(folder, "dir"):
            raise RecordingError(
                f"{folder} is missing; recording.yaml lists camera '{camera.name}', so {kind}/{camera.name}/ "
                "must hold index.csv and the files it names"
            )
        times: list[float] = []
        files: list[Path] = []
        lines: list[int] = []
        for line, row in _csv_rows(path, INDEX_COLUMNS, self._problem(kind) if self.lenient else None):
            try:
                t = _number(row["t"], f"{path} line {line}: column 't'")
                if times and t < times[-1]:
                    raise RecordingError(
                        f"{path} line {line}: t = {t!r} is earlier than the previous row's t = {times[-1]!r}; "
                        "expected rows in time order"
                    )
                file = folder / row["file"]
                if Path(row["file"]).is_absolute() or ".." in Path(row["file"]).parts:
                    raise RecordingError(f"{path} line {line}: file '{row['file']}' lies outside {folder}; "
                                         "expected the name of a file in that folder")
                if not row["file"] or not _is(file, "file"):
                    raise RecordingError(f"{path} line {line}: file '{row['file']}' does not exist in {folder}")
                _check_header(file, camera, label=kind == "labels", where=f"{path} line {line}")
            except RecordingError as exc:
                if not self.lenient:
                    raise
                self._problem(kind, line)(exc)
                continue
            times.append(t)
            files.append(file)
            lines.append(line)
        return _Index(path, np.asarray(times, dtype=np.float64), files, lines)

    def _check_label_times(self, camera: str, labels: _Index) -> None:
        for t, line in zip(labels.times.tolist(), labels.lines):
            if _at_time(self._images[camera].times, t) is None:
                error = RecordingError(
                    f"{labels.path} line {line}: t = {t!r} has no frame at that time in "
                    f"{self._images[camera].path}; expected each label to belong to a frame"
                )
                if not self.lenient:
                    raise error
                self._problem("labels", line)(error)  # e.g. its frame's row was skipped: never asked for

    def _state_rows(self, report: bool) -> Iterator[tuple[int, list[float], dict[str, float]]]:
        """(line, the 12 SPEC values, extra columns) per row, each cell checked.

        Lenient: a bad row is skipped (and, with `report`, recorded in `problems`); time
        going backwards and non-finite velocities pass, for the runtime to count.
        """
        path, last = self._states_path, -math.inf
        bad_row = (self._problem("states") if report else lambda error: None) if self.lenient else None
        for line, row in _csv_rows(path, STATE_COLUMNS, bad_row):
            try:
                values = [_number(row[c], f"{path} line {line}: column '{c}'",
                                  finite=not (self.lenient and c in VELOCITY_COLUMNS)) for c in STATE_COLUMNS]
                extra = {c: _number(v, f"{path} line {line}: column '{c}'", finite=not self.lenient)
                         for c, v in row.items() if c not in STATE_COLUMNS}
                if values[0] < last and not self.lenient:
                    raise RecordingError(
                        f"{path} line {line}: t = {values[0]!r} is earlier than the previous row's t = {last!r}; "
                        "expected rows in time order"
                    )
                if math.hypot(*values[4:8]) < 1e-9:
                    raise RecordingError(
                        f"{path} line {line}: quaternion (qx, qy, qz, qw) = {values[4:8]} has zero norm; "
                        "expected a rotation, e.g. 0,0,0,1 for none"
                    )
            except RecordingError as exc:
                if not self.lenient:
                    raise
                if report:
                    self._problem("states", line)(exc)
                continue
            last = values[0]
            yield line, values, extra


@dataclass(frozen=True)
class _FrameRef:
    """A frame before its image is decoded."""

    t: float
    camera: str
    file: Path
    where: str


def skipped_row_cause(error: RecordingError) -> str:
    """The skip cause of a row the lenient reader left out on opening (`Recording.problems`)."""
    return {"states": "bad_state_row", "labels": "bad_label_row"}.get(error.kind or "", "bad_frame_row")


def unreadable_cause(error: RecordingError) -> str:
    """The skip cause of an event that could not be read while streaming (`events(on_error=...)`)."""
    return "bad_state" if error.kind == "states" else "corrupt_image"


class EventStream:
    """Iterator over a recording's merged events that counts what it has consumed."""

    def __init__(self, recording: Recording, merged, on_error, start: int):
        self._recording, self._merged, self._on_error = recording, merged, on_error
        self.position = 0
        for _ in range(start):  # skip without decoding images
            if next(self._merged, None) is None:
                break
            self.position += 1

    def __iter__(self) -> EventStream:
        return self

    def __next__(self) -> RobotState | Frame:
        while True:
            item = next(self._merged)
            self.position += 1
            if not isinstance(item, _FrameRef):
                return item
            frame = self._recording._decode(item, self._on_error)
            if frame is not None:
                return frame


def _is(path: Path, kind: str) -> bool:
    """Path.is_file / is_dir, False also where the name itself is unusable (NUL byte, too long)."""
    try:
        return path.is_file() if kind == "file" else path.is_dir()
    except (OSError, ValueError):
        return False


def _at_time(times: np.ndarray, t: float) -> int | None:
    """Index of the entry of sorted `times` within LABEL_TIME_TOLERANCE of t, or None."""
    j = int(np.searchsorted(times, t))
    near = [k for k in (j - 1, j) if 0 <= k < len(times) and abs(times[k] - t) <= LABEL_TIME_TOLERANCE]
    return min(near, key=lambda k: abs(times[k] - t)) if near else None


def _imread(file: Path, flags: int) -> np.ndarray | None:
    try:
        return cv2.imread(str(file), flags)
    except cv2.error:  # e.g. a header that declares an image too large to allocate
        return None


def _load_yaml(path: Path) -> dict:
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path} cannot be read: {exc}") from None
    except (yaml.YAMLError, ValueError, LookupError, TypeError, AttributeError) as exc:  # e.g. !!float x
        raise RecordingError(f"{path} is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise RecordingError(f"{path}: expected a mapping with version, robot and cameras, got {data!r}")
    return data


def _robot(spec, path: Path) -> RobotInfo:
    if not isinstance(spec, dict):
        raise RecordingError(f"{path}: robot = {spec!r}; expected a mapping with footprint_width and footprint_length")
    unknown = set(spec) - ROBOT_KEYS
    if unknown:
        raise RecordingError(f"{path}: unknown key(s) robot.{sorted(unknown, key=repr)}; "
                             f"valid keys: {', '.join(sorted(ROBOT_KEYS))}")
    values = {}
    for key in ("footprint_width", "footprint_length", "base_height"):
        if key not in spec and key != "base_height":
            raise RecordingError(f"{path}: robot.{key} is missing; expected a length in metres > 0")
        value = spec.get(key, 0.0)
        number = value if _is_number(value) else None
        if number is None or not math.isfinite(number) or (key != "base_height" and number <= 0):
            raise RecordingError(
                f"{path}: robot.{key} = {value!r}; expected a finite number of metres"
                + (" > 0" if key != "base_height" else "")
            )
        values[key] = float(number)
    return RobotInfo(**values)


def _camera(name: str, spec, path: Path) -> CameraInfo:
    where = f"{path}: cameras.{name}"
    if not isinstance(spec, dict):
        raise RecordingError(f"{where} = {spec!r}; expected a mapping with {', '.join(sorted(CAMERA_KEYS))}")
    unknown = set(spec) - CAMERA_KEYS
    missing = {"width", "height", "K", "T_base_camera"} - set(spec)
    if unknown or missing:
        what = f"unknown key(s) {sorted(unknown, key=repr)}" if unknown else f"missing key(s) {sorted(missing)}"
        raise RecordingError(f"{where}: {what}; valid keys: {', '.join(sorted(CAMERA_KEYS))}")
    if not name or "/" in name or name in (".", ".."):
        raise RecordingError(f"{where}: camera name '{name}' cannot name a folder; expected e.g. 'front'")
    size = {}
    for key in ("width", "height"):
        value = spec[key]
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise RecordingError(f"{where}.{key} = {value!r}; expected a whole number of pixels > 0")
        size[key] = value
    use, weight = spec.get("use_for_training", True), spec.get("weight", 1)
    if not isinstance(use, bool):
        raise RecordingError(f"{where}.use_for_training = {use!r}; expected true or false")
    if not isinstance(weight, int) or isinstance(weight, bool) or weight < 1:
        raise RecordingError(f"{where}.weight = {weight!r}; expected a whole number >= 1")
    K, T = spec["K"], spec["T_base_camera"]
    try:
        if not (isinstance(K, list) and all(_is_number(k) for k in K)):
            raise InputError(f"{where}.K = {K!r}: expected a list of 9 numbers [fx, 0, cx, 0, fy, cy, 0, 0, 1]")
        K = check_intrinsics(K, what=f"{where}.K")
        if not (isinstance(T, list) and all(_is_number(v) for v in T)):
            raise InputError(f"{where}.T_base_camera = {T!r}: expected 7 numbers [x, y, z, qx, qy, qz, qw]")
        T = Pose.from_list(T, what=f"{where}.T_base_camera")
    except InputError as exc:
        raise RecordingError(str(exc)) from None
    return CameraInfo(name=name, K=K, T_base_camera=T, use_for_training=use, weight=weight, **size)


def _is_number(value) -> bool:
    """An int or float that converts to a float (10**400 would raise OverflowError); not a bool."""
    return isinstance(value, float) or (isinstance(value, int) and not isinstance(value, bool) and abs(value) < 2**1023)


def _csv_rows(path: Path, required: Sequence[str],
              bad_row: Callable[[RecordingError], None] | None = None) -> Iterator[tuple[int, dict[str, str]]]:
    """(line number, {column: cell}) per data row, after checking the header and row lengths.

    With `bad_row`, a row that is not CSV or has the wrong number of cells (a line cut
    short by a crash, a stray byte) goes to it and is skipped; bytes that are not UTF-8
    become U+FFFD, so the cell fails its own check. The header is always checked.
    """
    try:
        handle = path.open(newline="", encoding="utf-8", errors="strict" if bad_row is None else "replace")
    except OSError as exc:
        raise RecordingError(f"{path} cannot be read: {exc.strerror or exc}") from None
    with handle:
        reader = csv.reader(handle)
        try:
            header = [c.strip() for c in next(reader, [])]
        except (csv.Error, UnicodeDecodeError) as exc:
            raise RecordingError(f"{path} line 1: not readable as CSV: {exc}") from None
        missing = [c for c in required if c not in header]
        if missing or len(set(header)) != len(header):
            problem = f"missing column(s) {missing}" if missing else "a column name repeats"
            raise RecordingError(f"{path} line 1: header {header} has {problem}; expected columns {','.join(required)}")
        while True:
            try:
                row = next(reader, None)
                if row is None:
                    return
                if not row:
                    continue
                if len(row) != len(header):
                    raise RecordingError(
                        f"{path} line {reader.line_num}: {len(row)} cells {row}; expected {len(header)} as in the header"
                    )
            except (csv.Error, UnicodeDecodeError, RecordingError) as exc:
                error = exc if isinstance(exc, RecordingError) else \
                    RecordingError(f"{path} line {reader.line_num}: not readable as CSV: {exc}")
                if bad_row is None or isinstance(exc, UnicodeDecodeError):
                    raise error from None
                bad_row(error)
                continue
            yield reader.line_num, dict(zip(header, row))


def _number(text: str, where: str, finite: bool = True) -> float:
    try:
        value = float(text)
    except ValueError:
        raise RecordingError(f"{where} = {text!r}; expected a finite number") from None
    if finite and not math.isfinite(value):
        raise RecordingError(f"{where} = {text!r}; expected a finite number")
    return value


def _check_header(file: Path, camera: CameraInfo, *, label: bool, where: str) -> None:
    """Read only the image header: format and size (labels: also 8-bit grey)."""
    expected = (
        f"an 8-bit single-channel PNG of {camera.width}x{camera.height}" if label
        else f"a PNG or JPEG image of {camera.width}x{camera.height}"
    )
    try:
        with Image.open(file) as image:
            fmt, size, mode = image.format, image.size, image.mode
    except Exception as exc:  # whatever Pillow raises on a bad file, the file is what is wrong
        raise RecordingError(f"{where}: {file} is not a readable image ({exc}); expected {expected}") from None
    ok = fmt == "PNG" and mode == "L" if label else fmt in IMAGE_SUFFIXES
    if not ok or size != (camera.width, camera.height):
        raise RecordingError(f"{where}: {file} is a {fmt} image of {size[0]}x{size[1]} ({mode}); expected {expected}")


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
        robot_yaml = {"footprint_width": float(robot.footprint_width), "footprint_length": float(robot.footprint_length),
                      "base_height": float(robot.base_height)}
        cameras_yaml = {name: _camera_yaml(camera) for name, camera in self.cameras.items()}
        meta = {"version": VERSION, "robot": robot_yaml, "cameras": cameras_yaml}
        _robot(robot_yaml, self.path / "recording.yaml")  # the writer never writes what the reader refuses
        for name, spec in cameras_yaml.items():
            _camera(name, spec, self.path / "recording.yaml")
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


def _camera_yaml(camera: CameraInfo) -> dict:
    return {
        "width": int(camera.width), "height": int(camera.height),
        "K": [float(k) for k in np.asarray(camera.K).ravel()],
        "T_base_camera": camera.T_base_camera.to_list(),
        "use_for_training": bool(camera.use_for_training), "weight": int(camera.weight),
    }


def _png(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise RecordingError(f"cannot encode an image of shape {image.shape} as PNG")
    return data.tobytes()
