"""Which camera frame the feature process takes, and when (paper Sec. 3.2).

`FramePoser` holds each frame until odometry reaches its time and gives it the pose
there; `CameraScheduler` then decides which camera's frame is processed next.

Only one camera is processed at a time. Each camera keeps its newest unprocessed frame
(an older one is superseded: processing a stale view helps nobody), and the next frame
comes from the camera chosen by smooth weighted round-robin over the cameras that have
one waiting. With weights front=2, rear=1 and both always waiting the order is
front, rear, front, front, rear, front, ... : each camera gets its share, interleaved.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace
from typing import Callable

import torch

from ..core.geometry import Pose, PoseTrack
from ..core.types import Frame, RobotState


class CameraScheduler:
    def __init__(self, weights: dict[str, int]):
        if not weights or any(w < 1 for w in weights.values()):
            raise ValueError(f"camera weights must be >= 1, got {weights}")
        self.weights = dict(weights)
        self.credit = {name: 0 for name in weights}
        self.pending: dict[str, Frame] = {}
        self.superseded = 0  # frames replaced by a newer one before being processed

    def offer(self, frame: Frame) -> None:
        if frame.camera in self.pending:
            self.superseded += 1
        self.pending[frame.camera] = frame

    def next(self) -> Frame | None:
        """The next frame to process, or None when no camera has one waiting."""
        waiting = [name for name in self.weights if name in self.pending]
        if not waiting:
            return None
        total = sum(self.weights[name] for name in waiting)
        for name in waiting:
            self.credit[name] += self.weights[name]
        chosen = max(waiting, key=lambda name: self.credit[name])  # ties: declaration order
        self.credit[chosen] -= total
        return self.pending.pop(chosen)

    def state_dict(self) -> dict:
        """Credits and the frames waiting their turn (with runtime.max_frame_rate one waits between ticks)."""
        return {"credit": dict(self.credit), "superseded": self.superseded,
                "pending": [_frame_state(f) for f in self.pending.values()]}

    def load_state_dict(self, state: dict) -> None:
        self.credit.update(state["credit"])
        self.superseded = int(state["superseded"])
        self.pending = {f.camera: f for f in map(_frame_of, state.get("pending", []))}


class FramePoser:
    """Frames wait until odometry reaches their time, then get the base pose interpolated there.

    Skipped, through ``skip(cause, message)``: a frame not after its camera's previous one
    (``frame_time_backwards``); a frame in an odometry gap longer than `max_gap` seconds
    (``no_pose``); with `max_waiting`, the oldest waiting frame when more arrive before
    odometry catches up (``no_pose``). Both runtimes use it, so they pose frames alike.
    """

    def __init__(self, skip: Callable[[str, str], None], max_gap: float = 0.5, max_waiting: int | None = None):
        self.skip = skip
        self.track = PoseTrack(max_gap)
        self.max_waiting = max_waiting
        self.waiting: deque[Frame] = deque()
        self.last_frame_t: dict[str, float] = {}

    def add_state(self, state: RobotState) -> list[Frame]:
        """Take a state's pose; returns the frames it releases, posed."""
        latest = self.track.latest
        if state.T_world_base is not None and (latest is None or state.t > latest):
            self.track.add(state.t, state.T_world_base)
        return self._release()

    def add_frame(self, frame: Frame) -> list[Frame]:
        last = self.last_frame_t.get(frame.camera)
        if last is not None and frame.t <= last:
            self.skip("frame_time_backwards", f"{frame.source or frame.camera}: t = {frame.t} s is not after "
                                              f"the previous frame of camera '{frame.camera}' at {last} s")
            return []
        self.last_frame_t[frame.camera] = frame.t
        if self.max_waiting is not None and len(self.waiting) >= self.max_waiting:
            old = self.waiting.popleft()
            self.skip("no_pose", f"{old.source or old.camera} at t = {old.t} s: no odometry reached its time "
                                 f"while {self.max_waiting} newer frames arrived")
        self.waiting.append(frame)
        return self._release()

    def flush(self) -> list[Frame]:
        """The stream ended: every waiting frame gets what odometry there is."""
        return self._release(everything=True)

    def _release(self, everything: bool = False) -> list[Frame]:
        posed = []
        while self.waiting and (everything or (self.track.latest is not None
                                               and self.waiting[0].t <= self.track.latest)):
            frame = self.waiting.popleft()
            pose = self.track.at(frame.t)
            if pose is None:
                self.skip("no_pose", f"{frame.source or frame.camera}: no odometry within {self.track.max_gap} s "
                                     f"around t = {frame.t} s")
                continue
            posed.append(replace(frame, T_world_base=pose))
        return posed

    def state_dict(self) -> dict:
        return {"track": self.track.state_dict(), "last_frame_t": dict(self.last_frame_t),
                "waiting": [_frame_state(f) for f in self.waiting]}

    def load_state_dict(self, state: dict) -> None:
        self.track.load_state_dict(state["track"])
        self.last_frame_t = dict(state["last_frame_t"])
        self.waiting = deque(map(_frame_of, state["waiting"]))


def _frame_state(frame: Frame) -> dict:
    """A frame as checkpoint data: tensors and plain values only (weights-only loading)."""
    pose = None if frame.T_world_base is None else torch.from_numpy(frame.T_world_base.matrix.copy())
    return {"camera": frame.camera, "t": frame.t, "image": torch.from_numpy(frame.image), "source": frame.source,
            "pose": pose}


def _frame_of(state: dict) -> Frame:
    pose = state.get("pose")
    return Frame(camera=state["camera"], t=state["t"], image=state["image"].numpy(), source=state["source"],
                 T_world_base=None if pose is None else Pose(pose.numpy()))
