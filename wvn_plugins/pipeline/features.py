"""Feature extraction per camera frame (paper Fig. 3): image -> features -> segments -> embeddings.

`FeatureExtractor` checks and converts the image, resizes it to the configured size,
runs the backbone and the subsampler, checks what each returns (naming the plugin when
it breaks its contract) and pools one mean embedding per segment.

A subsampler that does not need the features (SLIC, random) can run in a worker thread
beside the backbone: torch, OpenCV and scikit-image's SLIC release the GIL, so its time
hides behind the backbone's - if a core is free for it. By default it runs beside a
backbone on an accelerator, or when torch leaves a CPU core unused (``runtime.threads``
below the core count): otherwise its thread and torch's fight over the cores
(docs/features.md has the measurements).

Image conversions: grey (H x W or H x W x 1) becomes RGB by repeating the channel;
RGBA (H x W x 4) drops the alpha channel. Anything else that is not H x W x 3 uint8
RGB is an `InputError`. Resizing uses area averaging when shrinking and bilinear
interpolation when enlarging. ``image_resize: squash`` resizes the whole image to the
configured size; ``crop`` resizes its largest centred box of that aspect ratio (the
release's shortest side to 224, centre crop), and `Extraction.region` says which part
of the image that was.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from typing import NamedTuple

import numpy as np
import torch

from ..core.images import Box, as_rgb, centre_box, resize, whole
from ..core.pooling import segment_means
from ..core.threads import one_torch_thread
from ..core.types import Features, Segments
from ..plugin.boundary import check_features, check_segments, guarded, plugin_label
from ..plugin.interfaces import Backbone, Subsampler

class Begun(NamedTuple):
    """A frame between `FeatureExtractor.begin` and `finish`: resized, through the backbone."""

    image: np.ndarray
    region: Box
    features: Features
    timings: dict[str, float]
    beside: Future | None  # the subsampler running beside the backbone, if it does
    start: float  # perf_counter at begin


class Extraction(NamedTuple):
    image: np.ndarray  # the resized H x W x 3 uint8 RGB image the backbone saw
    features: Features
    segments: Segments
    timings_ms: dict[str, float]  # per stage: resize, backbone, subsampler, pooling, total
    region: Box | None = None  # the part of the original image the backbone saw; None: all of it


class FeatureExtractor:
    """The per-frame stage: ``extractor(image, source) -> Extraction``.

    `image_size` is (height, width) as in the config's ``image_size``; `image_resize` is
    the config's ``image_resize`` ('squash' or 'crop'). `parallel`: run a
    subsampler that needs no features in a worker thread beside the backbone (True),
    never (False), or when a core is free for it (None, see the module doc). Call `close`
    (or use the extractor as a context manager) to stop that thread.
    """

    def __init__(self, backbone: Backbone, subsampler: Subsampler, image_size: tuple[int, int] = (224, 224),
                 parallel: bool | None = None, image_resize: str = "squash"):
        self.backbone, self.subsampler = backbone, subsampler
        self.image_size = (int(image_size[0]), int(image_size[1]))
        if image_resize not in ("squash", "crop"):
            raise ValueError(f"image_resize = {image_resize!r}: expected 'squash' or 'crop'")
        self.image_resize = image_resize
        if parallel is None:
            on_cpu = backbone.context.device.type == "cpu"
            parallel = not on_cpu or torch.get_num_threads() < (os.cpu_count() or 1)
        beside = parallel and not subsampler.needs_features
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="subsampler", initializer=one_torch_thread) \
            if beside else None
        self._labels = {"backbone": plugin_label("backbone", backbone), "subsampler": plugin_label("subsampler", subsampler)}
        self._extract = guarded(self._labels["backbone"], backbone.extract)
        self._segment = guarded(self._labels["subsampler"], subsampler.segment)

    def __call__(self, image: np.ndarray, source: str = "") -> Extraction:
        return self.finish(self.begin(image, source))

    def begin(self, image: np.ndarray, source: str = "") -> Begun:
        """The first half of a frame: resize and backbone (the subsampler starts beside it where it may)."""
        start = time.perf_counter()
        rgb = as_rgb(image, source)
        region = centre_box(rgb.shape[:2], self.image_size) if self.image_resize == "crop" else whole(rgb.shape[:2])
        resized = resize(np.ascontiguousarray(region.of(rgb)), self.image_size)
        timings = {"resize": _ms(start)}
        beside = self._worker.submit(_timed, self._segment, resized, None) if self._worker is not None else None
        features, timings["backbone"] = _timed(self._extract, resized)
        return Begun(resized, region, features, timings, beside, start)

    def finish(self, begun: Begun) -> Extraction:
        """The second half: subsampler (unless it ran beside the backbone), checks, pooling.

        Needs no more than one core and may run in another thread than `begin` (the replay
        takes its training steps meanwhile).
        """
        resized, features, timings = begun.image, begun.features, begun.timings
        if begun.beside is not None:
            labels, timings["subsampler"] = begun.beside.result()
            check_features(self._labels["backbone"], self.backbone, features)
        else:
            check_features(self._labels["backbone"], self.backbone, features)
            labels, timings["subsampler"] = _timed(
                self._segment, resized, features if self.subsampler.needs_features else None)
        check_segments(self._labels["subsampler"], labels, self.image_size)
        start = time.perf_counter()
        segments = Segments(map=labels, embeddings=segment_means(features.dense, labels))
        timings["pooling"] = _ms(start)
        timings["total"] = _ms(begun.start)
        return Extraction(resized, features, segments, timings, begun.region)

    def close(self) -> None:
        if self._worker is not None:
            self._worker.shutdown()

    def __enter__(self) -> FeatureExtractor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

def _timed(fn, *args):
    start = time.perf_counter()
    return fn(*args), _ms(start)


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000
