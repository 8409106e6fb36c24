"""Which camera's frame the feature process takes next (paper Sec. 3.2).

Only one camera is processed at a time. Each camera keeps its newest unprocessed frame
(an older one is superseded: processing a stale view helps nobody), and the next frame
comes from the camera chosen by smooth weighted round-robin over the cameras that have
one waiting. With weights front=2, rear=1 and both always waiting the order is
front, rear, front, front, rear, front, ... : each camera gets its share, interleaved.
"""

from __future__ import annotations

from .types import Frame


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
        return {"credit": dict(self.credit), "superseded": self.superseded}

    def load_state_dict(self, state: dict) -> None:
        self.credit.update(state["credit"])
        self.superseded = int(state["superseded"])
