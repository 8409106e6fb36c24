"""The recording reader (docs/recordings.md): validating on open, streaming on demand.

`Recording(path)` checks the whole folder when it opens (recording.yaml, every index
row, every image header, every states.csv row) without decoding images, then streams:
`states()`, `frames(camera)` and the merged, time-ordered `events()` read row by row.
Images decode while streaming; a file that fails to decode raises `RecordingError`, or
goes to an `on_error` callback so that a runtime can skip and count it.
"""

from __future__ import annotations

import csv
import heapq
import itertools
import math
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import cv2
import numpy as np
import yaml
from PIL import Image

from ...core.errors import InputError, RecordingError
from ...core.geometry import Pose
from ...core.types import CameraInfo, Frame, RobotState
from .schema import IMAGE_SUFFIXES, INDEX_COLUMNS, STATE_COLUMNS, VELOCITY_COLUMNS, parse_recording_yaml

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
                f"{meta_path} is missing; a recording folder holds recording.yaml, states.csv and images/ (docs/recordings.md)"
            )
        self.robot, self.cameras = parse_recording_yaml(_load_yaml(meta_path), meta_path)
        self._images = {name: self._index("images", cam) for name, cam in self.cameras.items()}
        self._labels = {
            name: self._index("labels", cam)
            for name, cam in self.cameras.items()
            if _is(self.path / "labels" / name, "dir")
        }
        for name, labels in self._labels.items():
            self._check_label_times(name, labels)
        # frames `frames_after` decoded (the replay's backbone lane): the event stream takes them as they are
        self._soon: dict[Path, Frame] = {}  # by file; those the stream has passed are dropped as it goes
        self._soon_lock = threading.Lock()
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

    def frames(self, camera: str, on_error: Callable[[RecordingError], None] | None = None,
               select: slice = slice(None)) -> Iterator[Frame]:
        """The frames of one camera in time order, decoded to RGB; `select` takes some of them (e.g. every
        other: ``slice(1, None, 2)``) without decoding the others.

        A file that does not decode raises `RecordingError`, or, given `on_error`, is handed
        to it and skipped.
        """
        for ref in itertools.islice(self._frame_refs(self._camera_name(camera)), select.start, select.stop,
                                    select.step):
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

    def _take(self, ref: _FrameRef, on_error) -> Frame | None:
        """The event stream's frame: decoded by `frames_after` already, or now."""
        with self._soon_lock:
            soon = self._soon.pop(ref.file, None)
            for file in [file for file, frame in self._soon.items() if frame.t < ref.t]:
                del self._soon[file]
        return soon if soon is not None else self._decode(ref, on_error)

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

    def frames_after(self, t: float, n: int, cameras: list[str] | None = None) -> list[Frame]:
        """The next `n` frames after time `t` (of `cameras`, default all), merged by time: what a replay will
        see soon (its backbone batches them). Files that do not decode are left out silently: the event
        stream reports them when it reaches them. The event stream takes these frames as they are instead of
        decoding them again."""
        refs: list[_FrameRef] = []
        for name in cameras if cameras is not None else list(self.cameras):
            index = self._images[name]
            first = int(np.searchsorted(index.times, t, side="right"))
            refs += [_FrameRef(float(index.times[i]), name, index.files[i], f"{index.path} line {index.lines[i]}")
                     for i in range(first, min(first + n, len(index.times)))]
        refs.sort(key=lambda ref: ref.t)
        frames = [frame for ref in refs[:n] if (frame := self._decode(ref, lambda error: None)) is not None]
        with self._soon_lock:  # decoded once: kept for the event stream, which takes them soon
            self._soon.update((Path(frame.source), frame) for frame in frames)
        return frames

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
        """(line, the 12 values of the format, extra columns) per row, each cell checked.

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
            frame = self._recording._take(item, self._on_error)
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

