"""The plugin slots as base classes: the four of the learning pipeline (docs/features.md) and, from
`navigation`, the three of the closed loop (docs/navigation.md).

A plugin class has a registered `name`, a `Params` model that declares its parameters
(type, default, one-line help, range), and a constructor ``(params, context)``. The
core validates a config against `Params` before anything is built, and checks what a
plugin returns at its boundary (`wvn_plugins.plugin.boundary`), naming the plugin on error.

    class Sobel(Subsampler):
        '''Segments from thresholded image gradients.'''
        name = "sobel"

        class Params(Params):
            levels: int = Field(8, ge=2, description="number of gradient bins")

        def segment(self, image, features):
            ...
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar

import numpy as np

from ..core.types import (Features, FrameEvent, MissionEvent, NavigationStepEvent, Prediction, RobotState,
                          RunStartedEvent, RunSummary, ScoredState, Segments, TrainingStepEvent)
from .base import Context, Params, Plugin
from .navigation import Follower, Mapper, Planner
from .slots import SLOT_NAMES

if TYPE_CHECKING:  # annotations only: the registry lists plugins (`wvn plugins`) without torch
    import torch

    from ..core.model import TraversabilityModel


class Backbone(Plugin):
    """RGB image (already resized to the configured size) -> dense features E x h x w."""

    dim: int  # E: set by the class or by __init__ when it depends on params
    # True: extract() depends on the image, the params and the weights the plugin holds alone, so the
    # feature cache may keep its output (docs/features.md, "Feature cache"). False for anything else.
    cacheable: ClassVar[bool] = True

    def extract(self, image: np.ndarray) -> Features:
        """`image` is H x W x 3 uint8 RGB. Return features on any device, float32."""
        raise NotImplementedError

    def extract_batch(self, images: list[np.ndarray]) -> list[Features]:
        """Several images of one size at once (the replay's `runtime.backbone_batch`); override where a
        batch runs faster than one image after another."""
        return [self.extract(image) for image in images]


class Subsampler(Plugin):
    """Resized image (+ features) -> segment map H x W of ids 0..N-1 (-1 = no segment).

    The core pools the dense features into one mean embedding per segment
    (`wvn_plugins.core.pooling`), so a subsampler only partitions the image.
    """

    # False: segment() ignores the features, so the runtime may run it beside the backbone.
    needs_features: ClassVar[bool] = True
    # True: segment() depends on the image and the params alone (not on a random generator's state), so the
    # feature cache may keep the segments of a subsampler that needs no features.
    cacheable: ClassVar[bool] = False

    def segment(self, image: np.ndarray, features: Features | None) -> torch.Tensor:
        """Return an int64 tensor of the image's height and width."""
        raise NotImplementedError


class Score(Plugin):
    """Robot state stream -> traversability score tau in [0, 1] with the pose it belongs to.

    `update` takes samples in time order and returns the scores that became known with
    this sample: none, one, or several (a score may wait for a later sample to pair
    streams by time), each a `ScoredState` with a finite `t` in time order, a `Pose` and
    `tau` in [0, 1]. `flush` returns what is still pending when the stream ends.
    `skipped`, if the score sets it, counts the states it could not use by cause
    (``{"non_finite": 2}``); the runtime reports them as ``score_<cause>``. The core
    checks all of this after every call (`plugin.boundary`) and reports a violation as
    the plugin's fault, naming it and its distribution.
    """

    skipped: dict[str, int]

    def update(self, state: RobotState) -> list[ScoredState]:
        raise NotImplementedError

    def flush(self) -> list[ScoredState]:
        return []


class InferenceMode(Plugin):
    """Model + features + segments -> traversability and confidence at the original image size."""

    def predict(
        self,
        model: TraversabilityModel,
        features: Features,
        segments: Segments,
        size: tuple[int, int],
    ) -> Prediction:
        """`size` is (height, width) of the original image."""
        raise NotImplementedError


class Observer(Plugin):
    """Watches a run: gets its events, changes nothing (a logger, a viewer, a dashboard).

    Unlike a slot, a run has any number of observers. One is configured under
    ``observers: {NAME: {enabled: ..., params: {...}}}`` and built once per run with its
    `Params`; it runs only where enabled (`enabled_by_default` when the config does not
    name it). Each method gets one event (docs/outputs.md, "Observers"); an exception it
    raises is counted as ``observer_error`` and the run goes on.
    """

    enabled_by_default: ClassVar[bool] = False  # an observer that writes files runs only where asked for

    def on_run_started(self, event: RunStartedEvent) -> None:
        """Before the first event: the output folder, whether the run resumes, cameras, robot, config."""

    def on_frame_processed(self, event: FrameEvent) -> None:
        """A camera frame went through feature extraction (and inference)."""

    def on_training_step(self, event: TrainingStepEvent) -> None:
        """The trainer made one optimisation step."""

    def on_mission_updated(self, event: MissionEvent) -> None:
        """Once a second of recording time: the mission graph and the new footprints."""

    def on_navigation_step(self, event: NavigationStepEvent) -> None:
        """`wvn navigate`: one step of the closed loop (pose, goal, map, planned path, command)."""

    def on_run_finished(self, summary: RunSummary) -> None:
        """The run ended and wrote its outputs (`summary.metrics` is its metrics.json)."""

    def outputs(self) -> list[str]:
        """Where this run went: the files this observer wrote, or the address it streamed to (the run's closing
        summary lists them)."""
        return []


OBSERVER_HOOKS = ("on_run_started", "on_frame_processed", "on_training_step", "on_mission_updated",
                  "on_navigation_step", "on_run_finished")
SLOTS: dict[str, type[Plugin]] = dict(zip(SLOT_NAMES, (Backbone, Subsampler, Score, InferenceMode, Mapper, Planner,
                                                      Follower)))
__all__ = ["Backbone", "Context", "Follower", "InferenceMode", "Mapper", "OBSERVER_HOOKS", "Observer", "Params",
           "Planner", "Plugin", "SLOTS", "Score", "Subsampler"]
