"""The online learning process (paper Fig. 2, right half), shared by both runtimes.

States go in and become scores, footprints and, reprojected into the mission graph,
per-segment labels; extracted frames go in and become mission nodes; the trainer steps
at `train_rate` per second of the stream's own clock; model weights come out. It never
touches images beyond what a frame hands it and never runs the backbone.
"""

from __future__ import annotations

import ctypes
from collections import Counter, defaultdict

import torch

from ..config import Config
from ..plugin.boundary import check_scored, check_skipped, check_state, guarded, plugin_label
from ..core.geometry import Pose
from ..core.images import centre_box
from ..plugin.interfaces import Score
from .trainer import StepResult, Trainer
from .mission import MissionGraph
from .supervision import Footprint, SupervisionGraph
from ..core.errors import InputError, PluginError
from ..core.types import CameraInfo, RobotInfo, RobotState, ScoredState, Segments

CURVE_KEYS = ("step", "t", "loss_total", "loss_trav", "loss_reco", "threshold")


class Learner:
    def __init__(self, config: Config, robot: RobotInfo, cameras: dict[str, CameraInfo], dim: int,
                 score: Score, device: torch.device = torch.device("cpu")):
        self.config = config
        self.robot = robot
        self.cameras = cameras
        self.score = score
        self.score_label = plugin_label("score", score)
        self.supervision = SupervisionGraph(config.supervision, robot.footprint_width, robot.base_height)
        self.mission = MissionGraph(config.mission)
        self.trainer = Trainer(dim, config.learning, device)
        self.period = 1.0 / config.learning.train_rate
        self.next_step: float | None = None  # stream time of the next training step
        self.last_state_t: float | None = None
        self.skipped: Counter[str] = Counter()
        self.curves: dict[str, list] = defaultdict(list)  # per training step
        self.threshold_kept = 0  # steps that kept the previous threshold (one-class batch)
        self.fresh_footprints: list[Footprint] = []  # since the runtime last took them (`take_footprints`)
        self._trim_heap = _heap_trimmer()

    @property
    def model(self):
        return self.trainer.model

    def add_state(self, state: RobotState) -> int:
        """Score a state and reproject the footprints it completes; returns the footprints added."""
        self.last_state_t = state.t
        footprints = 0
        for scored in self._scored(self.score.update, state):
            footprints += self._reproject(scored)
        return footprints

    def release_memory(self) -> None:
        """Hand the heap's free pages back to the OS; the runtimes call it once a second.

        glibc serves the frames' images and maps from heaps that fragment and never
        shrink: without this, RSS grew by ~135 MiB a minute of a 5 fps replay (6-minute
        benchmarks/long_mission.py run: 923 -> 1599 MiB; with it 884 -> 909 MiB). A trim
        takes ~2 ms. (Forcing such blocks into their own mappings instead, M_MMAP_THRESHOLD,
        also bounded RSS but page-faulted every large tensor: ViT-S/16 76 vs 48 ms a frame.)
        """
        self._trim_heap()

    def add_frame(self, t: float, camera: str, T_world_base: Pose, image, segments: Segments) -> bool:
        """Offer an extracted frame to the mission graph; True when it became a node."""
        info = self.cameras[camera]
        if not info.use_for_training:
            return False
        if self.config.image_resize == "crop":  # the node's camera sees what the backbone saw
            height, width = self.config.image_size
            info = info.cropped(*centre_box((info.height, info.width), (height, width)))
        node = self.mission.add(t, info, T_world_base, image, segments, track=self.supervision.footprints)
        return node is not None

    def train_until(self, t: float) -> list[StepResult]:
        """Run the training steps due up to stream time t (train_rate per second)."""
        if self.next_step is None:
            self.next_step = t
        results = []
        while self.next_step <= t:
            skipped_before = self.trainer.non_finite_steps
            result = self.trainer.step(self.mission.valid_nodes(), self.next_step)
            self.next_step += self.period
            if result is None:
                if self.trainer.non_finite_steps > skipped_before:
                    self.skipped["non_finite_loss"] += 1
                continue
            results.append(result)
            for key in CURVE_KEYS:
                self.curves[key].append(getattr(result, key))
            self.threshold_kept += bool(result.threshold_kept)
        return results

    def finish(self) -> None:
        """End of stream: score what the score still holds back."""
        for scored in self._scored(self.score.flush):
            self._reproject(scored)

    def _scored(self, call, *args) -> list:
        """What the score plugin returned, and the `skipped` the core reads from it, checked at its boundary."""
        scored = check_scored(self.score_label, guarded(self.score_label, call)(*args))
        check_skipped(self.score_label, self.score)
        return scored

    def _reproject(self, scored: ScoredState) -> int:
        try:
            footprints = self.supervision.add(scored)
        except InputError as exc:  # a score out of time order: the plugin's fault, named as such
            raise PluginError(f"{self.score_label} returned a score the supervision graph refuses: {exc}") from exc
        for footprint in footprints:
            self.mission.reproject(footprint)
        self.fresh_footprints += footprints
        return len(footprints)

    def take_footprints(self) -> list[Footprint]:
        """The footprints added since the last call (for observers), and forget them."""
        taken, self.fresh_footprints = self.fresh_footprints, []
        return taken

    # --- checkpoints --------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {
            "score": check_state(self.score_label, guarded(self.score_label, self.score.state_dict)()),
            "supervision": self.supervision.state_dict(),
            "mission": self.mission.state_dict(),
            "trainer": self.trainer.state_dict(),
            "next_step": self.next_step,
            "last_state_t": self.last_state_t,
            "skipped": dict(self.skipped),
            "curves": {k: list(v) for k, v in self.curves.items()},
            "threshold_kept": self.threshold_kept,
        }

    def load_state_dict(self, state: dict) -> None:
        cfg = self.config
        guarded(self.score_label, self.score.load_state_dict)(state["score"])
        check_skipped(self.score_label, self.score)
        self.supervision = SupervisionGraph.from_state_dict(
            state["supervision"], cfg.supervision, self.robot.footprint_width, self.robot.base_height)
        self.mission = MissionGraph.from_state_dict(state["mission"], cfg.mission)
        self.trainer.load_state_dict(state["trainer"])
        self.next_step = state["next_step"]
        self.last_state_t = state["last_state_t"]
        self.skipped = Counter(state["skipped"])
        self.curves = defaultdict(list, {k: list(v) for k, v in state["curves"].items()})
        self.threshold_kept = int(state["threshold_kept"])


def _heap_trimmer():
    """glibc's malloc_trim, or a no-op without glibc: see `Learner.release_memory`."""
    try:
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return lambda: None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return lambda: trim(0)
