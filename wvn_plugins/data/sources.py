"""Sensor sources for the live runtime: what a ROS node or a robot driver feeds.

A source says what robot and cameras it has and hands out camera frames and robot
states in arrival order. A driver either implements the protocol (`Source`: name,
robot, cameras, skipped, start, get, finished, close) or, simpler, feeds a
`QueueSource` from its callbacks::

    source = QueueSource(robot=RobotInfo(0.4, 0.8), cameras={"front": front_info})
    # in the image callback (any thread):
    source.put_frame("front", stamp, rgb)               # H x W x 3 uint8, the camera's size
    # in the odometry / command callback:
    source.put_state(RobotState(t=stamp, T_world_base=pose, v=(vx, vy), cmd=(cx, cy)))
    # on shutdown:
    source.close()

`RecordingPlayback(recording, speed)` plays a recording folder (docs/recordings.md) in
wall-clock time: each event is handed out when ``(t - t_first) / speed`` seconds have
passed since `start()`.

A `QueueSource` is bounded, so a stalled consumer cannot grow memory: at most
`max_frames` frames wait (a new frame then drops the oldest waiting one: the camera
scheduler would supersede it anyway) and at most `capacity` events in all (then the
oldest event goes). Drops are counted in `skipped`.
"""

from __future__ import annotations

import math
import numbers
import threading
import time
from collections import Counter, deque
from pathlib import Path
from typing import Mapping, Protocol, runtime_checkable

from ..core.errors import InputError, RecordingError
from ..core.images import as_rgb
from .recording import Recording, skipped_row_cause, unreadable_cause
from ..core.types import CameraInfo, Frame, RobotInfo, RobotState


@runtime_checkable
class Source(Protocol):
    """What the live runtime reads. `get` and `finished` are called from one thread."""

    @property
    def name(self) -> str:
        """For messages and metrics, e.g. "recording /data/walk" or "ros"."""

    @property
    def robot(self) -> RobotInfo: ...

    @property
    def cameras(self) -> Mapping[str, CameraInfo]: ...

    @property
    def skipped(self) -> Mapping[str, int]:
        """Events the source itself dropped, by cause."""

    def start(self) -> None:
        """Begin delivering; called once, when both processes are ready."""

    def get(self, timeout: float) -> Frame | RobotState | None:
        """The next event in arrival order, or None when none arrived within `timeout` seconds."""

    @property
    def finished(self) -> bool:
        """True once no event will come any more and all were got."""

    def close(self) -> None:
        """Stop delivering (idempotent); events still queued may still be got."""


class QueueSource:
    """A thread-safe, bounded queue of frames and states that any driver can feed."""

    def __init__(self, robot: RobotInfo, cameras: Mapping[str, CameraInfo] | list[CameraInfo], *,
                 name: str = "queue", capacity: int = 10_000, max_frames: int = 8):
        if isinstance(cameras, (list, tuple)):
            cameras = {camera.name: camera for camera in cameras}
        if not cameras or not all(isinstance(c, CameraInfo) for c in cameras.values()):
            raise InputError(f"source '{name}': cameras = {cameras!r}; expected a mapping of names to CameraInfo "
                             "(at least one camera)")
        if not isinstance(robot, RobotInfo):
            raise InputError(f"source '{name}': robot = {robot!r}; expected a RobotInfo(footprint_width, "
                             "footprint_length)")
        if capacity < 2 or not 1 <= max_frames < capacity:
            raise InputError(f"source '{name}': capacity = {capacity}, max_frames = {max_frames}; expected "
                             "1 <= max_frames < capacity")
        self.name, self.robot, self.cameras = name, robot, dict(cameras)
        self.capacity, self.max_frames = capacity, max_frames
        self.skipped: Counter[str] = Counter()
        self._events: deque[Frame | RobotState] = deque()
        self._frames = 0  # frames in _events
        self._closed = False
        self._ready = threading.Condition()

    def start(self) -> None:
        pass

    def put_frame(self, camera: str, t: float, image, source: str = "") -> None:
        """Queue an RGB image (H x W x 3 uint8; grey and RGBA are converted) taken at time t."""
        info = self.cameras.get(camera)
        if info is None:
            raise InputError(f"source '{self.name}': frame of camera '{camera}'; cameras: {', '.join(self.cameras)}")
        what = source or f"camera '{camera}' at t = {t}"
        _check_time(t, f"source '{self.name}': {what}")
        image = as_rgb(image, what)
        if image.shape[:2] != (info.height, info.width):
            raise InputError(f"source '{self.name}': {what}: image of {image.shape[1]}x{image.shape[0]}; expected "
                             f"{info.width}x{info.height}, the size its camera info (K) is for")
        self._put(Frame(camera=camera, t=float(t), image=image, source=source))

    def put_state(self, state: RobotState) -> None:
        """Queue a robot state (pose and/or measured and commanded velocity)."""
        if not isinstance(state, RobotState):
            raise InputError(f"source '{self.name}': put_state got a {type(state).__name__}; expected a RobotState")
        _check_time(state.t, f"source '{self.name}': state")
        self._put(state)

    def get(self, timeout: float) -> Frame | RobotState | None:
        with self._ready:
            if not self._events and not self._closed:
                self._ready.wait(max(0.0, timeout))
            if not self._events:
                return None
            event = self._events.popleft()
            self._frames -= isinstance(event, Frame)
            return event

    @property
    def finished(self) -> bool:
        with self._ready:
            return self._closed and not self._events

    def close(self) -> None:
        with self._ready:
            self._closed = True
            self._ready.notify_all()

    def _put(self, event: Frame | RobotState) -> None:
        with self._ready:
            if self._closed:
                self.skipped["after_close"] += 1
                return
            if isinstance(event, Frame):
                if self._frames >= self.max_frames:  # drop the oldest waiting frame
                    oldest = next(i for i, e in enumerate(self._events) if isinstance(e, Frame))
                    del self._events[oldest]
                    self._frames -= 1
                    self.skipped["source_frame_dropped"] += 1
                self._frames += 1
            if len(self._events) >= self.capacity:
                dropped = self._events.popleft()
                self._frames -= isinstance(dropped, Frame)
                self.skipped[f"source_{'frame' if isinstance(dropped, Frame) else 'state'}_dropped"] += 1
            self._events.append(event)
            self._ready.notify()


class RecordingPlayback(QueueSource):
    """A recording played in wall-clock time: an event is handed out (t - t_first) / speed s after start()."""

    def __init__(self, recording: str | Path, speed: float = 1.0, **kwargs):
        if not (isinstance(speed, (int, float)) and math.isfinite(speed) and speed > 0):
            raise InputError(f"playback speed = {speed!r}; expected a number > 0 (1 = real time, 2 = twice as fast)")
        self.recording = Recording(recording, lenient=True)
        self.speed = float(speed)
        super().__init__(self.recording.robot, self.recording.cameras,
                         name=f"recording {self.recording.path}", **kwargs)
        for problem in self.recording.problems:  # rows the lenient reader skipped on open
            self.skipped[skipped_row_cause(problem)] += 1
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._play, name="recording-playback", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def get(self, timeout: float) -> Frame | RobotState | None:
        if self.error is not None:
            raise RecordingError(f"playing {self.recording.path} failed: {type(self.error).__name__}: "
                                 f"{self.error}") from self.error
        return super().get(timeout)

    def close(self) -> None:
        self._stop.set()
        super().close()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def _play(self) -> None:
        try:
            t_first = self.recording.time_span()[0]
            started = time.monotonic()
            for event in self.recording.events(on_error=self._corrupt):
                delay = started + (event.t - t_first) / self.speed - time.monotonic()
                if self._stop.wait(delay) if delay > 0 else self._stop.is_set():
                    return
                if isinstance(event, Frame):
                    self.put_frame(event.camera, event.t, event.image, event.source)
                else:
                    self.put_state(event)
        except BaseException as exc:  # handed to the consumer by get()
            self.error = exc
        finally:
            QueueSource.close(self)

    def _corrupt(self, error: RecordingError) -> None:
        self.skipped[unreadable_cause(error)] += 1


def _check_time(t, what: str) -> None:
    if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(t):
        raise InputError(f"{what}: t = {t!r}; expected a finite time in seconds")
