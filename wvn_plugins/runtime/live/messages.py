"""What the two processes of the live runtime send each other: typed records, pickled by the queues.

Weights travel as the model's state_dict in numpy arrays (confidence statistics and
threshold included), so nothing depends on shared memory a killed process could leave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ...core.types import MissionEvent, RobotState
from ...learning.trainer import StepResult
from ...report.metrics import Mission, TimingStats, Training

Arrays = dict[str, np.ndarray]


# --- feature process -> learning process ----------------------------------------------------


@dataclass(frozen=True)
class States:
    states: list[RobotState]


@dataclass(frozen=True)
class ExtractedFrame:
    t: float
    camera: str
    T_world_base: np.ndarray  # 4 x 4
    segment_map: np.ndarray  # H x W int16
    embeddings: np.ndarray  # N x E float32
    image: np.ndarray | None  # the resized image, with send_images=True


@dataclass(frozen=True)
class Stop:
    """Finish: flush the score, write model.pt, report."""


@dataclass(frozen=True)
class Save:
    """Write the model as it is now to `path` (a model file) and answer with `Saved`; with `checkpoint`,
    the learner's whole state instead (`CHECKPOINT`: model, optimiser, graphs, score)."""

    path: str
    checkpoint: bool = False


@dataclass(frozen=True)
class Pause:
    """Take no training steps while `paused` (none are caught up afterwards); states and frames still arrive."""

    paused: bool


# --- learning process -> feature process ----------------------------------------------------


@dataclass(frozen=True)
class Ready:
    pid: int
    weights: Arrays  # the seeded initial weights


@dataclass(frozen=True)
class Weights:
    steps: int  # trainer steps these weights hold
    weights: Arrays


@dataclass(frozen=True)
class Steps:
    steps: list[StepResult]  # t on the source's clock (the newest state the learner had)


@dataclass(frozen=True)
class MissionUpdate:
    """For the observers (`on_mission_updated`): sent only when the feature process has any."""

    event: MissionEvent


@dataclass(frozen=True)
class LearnerReport:
    """The learning process's part of metrics.json."""

    pid: int
    threads: int
    wall_s: float
    states: int
    frames: int  # received
    frames_added: int  # became mission nodes
    mission: Mission
    training: Training
    threshold: float
    steps_per_s: float | None  # while training, wall clock
    timings_ms: dict[str, TimingStats]
    skipped: dict[str, int]
    skip_details: dict[str, list[str]]
    stopped_by: str  # "request" (the feature process asked), or the signal it received


@dataclass(frozen=True)
class Done:
    report: LearnerReport


@dataclass(frozen=True)
class Saved:
    path: str
    steps: int
    error: str | None  # "Type: message" when the file could not be written (the learner goes on)


@dataclass(frozen=True)
class Failed:
    error: str  # "Type: message"
    traceback: str


ToLearner = States | ExtractedFrame | Stop | Save | Pause
FromLearner = Ready | Weights | Steps | MissionUpdate | Saved | Done | Failed


def arrays(state_dict: dict[str, torch.Tensor]) -> Arrays:
    return {k: v.detach().cpu().numpy() for k, v in state_dict.items()}


def tensors(weights: Arrays) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(v) for k, v in weights.items()}
