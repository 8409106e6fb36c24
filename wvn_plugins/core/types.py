"""What flows between the pipeline stages (docs/features.md), as typed dataclasses.

Data flows one way: recording or robot -> `Frame` and `RobotState` -> `Features` ->
`Segments` -> mission graph -> labels -> trainer -> model -> `Prediction`.
Images are numpy arrays (H x W x 3, uint8, RGB); learned quantities are torch tensors.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from .geometry import Pose

if TYPE_CHECKING:  # annotations only: listing plugins (`wvn plugins`) must not import torch
    import torch

    from .grid import GridMap


@dataclass(frozen=True, eq=False)
class CameraInfo:
    """One camera of a recording: pinhole intrinsics at the image's native size and its mounting."""

    name: str
    width: int
    height: int
    K: np.ndarray  # 3 x 3, row-major as in recording.yaml
    T_base_camera: Pose  # optical frame (z forward, x right, y down) in the base frame
    use_for_training: bool = True
    weight: int = 1  # weighted round-robin share (paper Sec. 3.2)

    def cropped(self, top: int, left: int, height: int, width: int) -> CameraInfo:
        """The same camera seeing only the sub-image of rows top.. and columns left.. of its image."""
        K = np.array(self.K, dtype=np.float64)
        K[0, 2] -= left
        K[1, 2] -= top
        return replace(self, width=int(width), height=int(height), K=K)


@dataclass(frozen=True)
class RobotInfo:
    """The robot: footprint size (m) and the base frame's height above the ground."""

    footprint_width: float
    footprint_length: float
    base_height: float = 0.0  # metres of the base frame above the ground the footprint is drawn on


@dataclass(frozen=True, eq=False)
class Frame:
    """One camera image with the time it was taken and, once known, the base pose then."""

    camera: str
    t: float  # seconds
    image: np.ndarray  # H x W x 3 uint8 RGB
    T_world_base: Pose | None = None
    source: str = ""  # where the image came from (a file path), for error messages


@dataclass(frozen=True, eq=False)
class RobotState:
    """One sample of the robot's state stream.

    Measured and commanded velocities may come from different streams at different
    rates: either may be None in a given sample. `extra` carries further named signals
    (extra columns of states.csv, IMU values, ...) for third-party scores.
    """

    t: float
    T_world_base: Pose | None = None
    v: tuple[float, float] | None = None  # measured body-frame (vx, vy), m/s
    cmd: tuple[float, float] | None = None  # commanded body-frame (vx, vy), m/s
    extra: Mapping[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class ScoredState:
    """A traversability score tau in [0, 1] at a time and base pose: one footprint sample."""

    t: float
    T_world_base: Pose
    tau: float


@dataclass(eq=False)
class Features:
    """Dense features of one image as the backbone saw it (resized to the configured size)."""

    dense: torch.Tensor  # E x h x w, float32
    stride: float  # input pixels per feature cell
    extras: dict[str, torch.Tensor] = field(default_factory=dict)  # e.g. "codes" from STEGO

    @property
    def dim(self) -> int:
        return int(self.dense.shape[0])


@dataclass(eq=False)
class Segments:
    """A weak segmentation of the resized image and the mean feature of each segment."""

    map: torch.Tensor  # H x W int64, ids 0..N-1, -1 = pixel in no segment
    embeddings: torch.Tensor  # N x E float32

    @property
    def count(self) -> int:
        return int(self.embeddings.shape[0])


@dataclass(eq=False)
class Prediction:
    """Traversability and confidence at the input image's size, both in [0, 1]."""

    traversability: np.ndarray  # H x W float32
    confidence: np.ndarray  # H x W float32


# Events handed to observer hooks (hookspecs.py). They are plain data: an observer must
# not keep references into them beyond the call if it wants to stay cheap.


@dataclass(frozen=True, eq=False)
class RunStartedEvent:
    """A run is set up and about to take its first event (`on_run_started`)."""

    out_dir: str  # the run's output folder: an observer writes its own files here
    resumed: bool  # `wvn run --resume`: the earlier steps happened in an earlier process
    runtime: str  # "replay", "live" or "navigate"
    config: Mapping[str, Any]  # the validated config, as plain data
    cameras: Mapping[str, CameraInfo]
    robot: RobotInfo
    t_start: float | None  # the recording's first stamp (replay; navigate: 0.0); None in live until the first event
    labels: bool = False  # the recording has ground-truth labels (evaluation scores will come)


@dataclass(frozen=True, eq=False)
class FrameEvent:
    frame: Frame  # as the source gave it (image at its own size), its T_world_base set
    segments: int  # number of segments
    prediction: Prediction | None  # None when inference was skipped for this frame (runtime.infer_every)
    added_to_mission: bool  # replay: it became a mission node; live: it was sent to the learning process
    timings_ms: Mapping[str, float]  # milliseconds per stage of this frame: "resize", "backbone", "subsampler", ...
    segment_map: np.ndarray | None = None  # H x W int ids at the backbone's image size (-1: no segment)
    threshold: float | None = None  # of the weights the prediction was made with
    scores: Mapping[str, float] | None = None  # with labels, when this frame was scored: "auroc", "accuracy"


LOSS_KEYS: tuple[str, ...] = ("total", "trav", "reco")
"""The keys of `TrainingStepEvent.losses`: "total" = learning.w_trav * "trav" + learning.w_reco * "reco";
"trav" the traversability loss over the labelled segments, "reco" the reconstruction loss over the
traversed ones (docs/learning.md)."""


@dataclass(frozen=True, eq=False)
class MissionEvent:
    """Once a second of recording time: the mission graph and the footprints added since the last one."""

    t: float
    node_positions: np.ndarray  # N x 3 world positions of every mission node's camera, oldest first
    node_labels: np.ndarray  # N: mean label of a node's painted segments; NaN where nothing is painted yet
    footprints: np.ndarray  # M x 4 x 3 world polygons of the footprints added since the last event
    footprint_tau: np.ndarray  # M


@dataclass(frozen=True, eq=False)
class TrainingStepEvent:
    step: int  # steps done, this one included: 1, 2, ...
    t: float  # the step's time on the recording's (the source's) clock, as its stamps
    losses: Mapping[str, float]  # one value per LOSS_KEYS key
    threshold: float  # the model's traversability threshold after this step


@dataclass(frozen=True, eq=False)
class NavigationStepEvent:
    """`wvn navigate`, once per step of the closed loop (`navigation.frame_rate`): the robot, its goal and what the
    mapper, planner and follower gave."""

    t: float  # seconds of autonomous driving since the first goal (the closed loop's clock, kept over a resume)
    goal_index: int  # 0, 1, ... into the run's goals
    goal: tuple[float, float]  # world xy
    pose: tuple[float, float, float]  # x, y, yaw of the base in the world frame, as the command is given
    grid: GridMap | None  # the map the latest plan was made on (NaN traversability: unknown); None before one
    path: np.ndarray | None  # N x 2 world xy of the latest plan; None when the planner found no path
    command: tuple[float, float]  # the follower's command: forward m/s, turn rate rad/s
    replanned: bool  # this step planned: `grid` and `path` are new
    images: Mapping[str, np.ndarray]  # per camera the H x W x 3 uint8 RGB image rendered this step
    predictions: Mapping[str, Prediction]  # per camera the baseline's per-pixel traversability (0.5: its threshold;
    # obstacles 0) and confidence on that image, as the mapper got them


@dataclass(frozen=True, eq=False)
class RunSummary:
    out_dir: str | None  # the run's output folder
    metrics: Mapping[str, Any]  # what metrics.json holds (docs/metrics.md)
