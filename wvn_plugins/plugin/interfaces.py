"""The four plugin slots as base classes (docs/features.md).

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

import inspect
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict

from ..core.model import TraversabilityModel
from ..core.types import Features, Prediction, RobotState, ScoredState, Segments
from .slots import SLOT_NAMES


class Params(BaseModel):
    """Base of a plugin's declared parameters: strict types; unknown keys, NaN and inf rejected."""

    model_config = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)


@dataclass(frozen=True)
class Context:
    """What the runtime hands every plugin it builds."""

    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    seed: int = 0
    origin: str = ""  # the distribution it came from, as error messages name it; "" when built by hand


_Params = Params  # inside Plugin the class attribute `Params` hides the base model's name


class Plugin:
    """Base of every plugin class."""

    name: ClassVar[str]
    Params: ClassVar[type[Params]] = Params

    def __init__(self, params: _Params | None = None, context: Context | None = None):
        self.params = params if params is not None else type(self).Params()
        self.context = context if context is not None else Context()

    def state_dict(self) -> dict:
        """State that must survive a checkpoint (filter state, random generators); plain data and tensors."""
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass

    @classmethod
    def summary(cls) -> str:
        """The first line of the class docstring: shown by ``wvn plugins``."""
        doc = inspect.getdoc(cls) or ""
        return doc.strip().splitlines()[0] if doc.strip() else ""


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


SLOTS: dict[str, type[Plugin]] = dict(zip(SLOT_NAMES, (Backbone, Subsampler, Score, InferenceMode)))
