"""Feature extraction per camera frame (paper Fig. 3): image -> features -> segments -> embeddings.

`FeatureExtractor` checks and converts the image, resizes it to the configured size,
runs the backbone and the subsampler, checks what each returns (naming the plugin when
it breaks its contract) and pools one mean embedding per segment.

A subsampler that does not need the features (SLIC, random) can run in a worker thread
beside the backbone: torch, OpenCV and scikit-image's SLIC release the GIL, so its time
hides behind the backbone's - if a core is free for it. By default it runs beside a
backbone on an accelerator, or when torch leaves a CPU core unused (``runtime.threads``
below the core count). Measured on two cores: beside ViT-S/16 on one torch thread, SLIC
costs the frame nothing (83 ms vs 112 ms in turn); beside two torch threads, the
threads fight over the cores and the ViT slows several-fold.

Image conversions: grey (H x W or H x W x 1) becomes RGB by repeating the channel;
RGBA (H x W x 4) drops the alpha channel. Anything else that is not H x W x 3 uint8
RGB is an `InputError`. Resizing uses area averaging when shrinking and bilinear
interpolation when enlarging.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from typing import NamedTuple

import cv2
import numpy as np
import torch

from ..core.errors import InputError, PluginError, WvnError
from ..plugin.interfaces import Backbone, Subsampler
from ..core.pooling import segment_means
from ..core.types import Features, Segments

EXPECTED_IMAGE = "an RGB image as a uint8 array H x W x 3 (grey H x W or H x W x 1 and RGBA H x W x 4 are converted)"


class Begun(NamedTuple):
    """A frame between `FeatureExtractor.begin` and `finish`: resized, through the backbone."""

    image: np.ndarray
    features: Features
    timings: dict[str, float]
    beside: Future | None  # the subsampler running beside the backbone, if it does
    start: float  # perf_counter at begin


class Extraction(NamedTuple):
    image: np.ndarray  # the resized H x W x 3 uint8 RGB image the backbone saw
    features: Features
    segments: Segments
    timings_ms: dict[str, float]  # per stage: resize, backbone, subsampler, pooling, total


def plugin_label(slot: str, plugin: object) -> str:
    """How messages name a plugin: "backbone 'dino' (distribution 'wvn-plugins' 0.1.0)".

    The distribution is known when the plugin was built from the registry
    (`wvn_plugins.pipeline.build.construct` records it); otherwise only the slot and name.
    """
    origin = getattr(plugin, "_wvn_origin", None)
    return f"{slot} '{getattr(plugin, 'name', type(plugin).__name__)}'" + (f" ({origin})" if origin else "")


def guarded(label: str, fn):
    """`fn`, with an exception that is not a `WvnError` turned into a `PluginError` naming the plugin."""
    def call(*args):
        try:
            return fn(*args)
        except WvnError:
            raise
        except Exception as exc:  # the plugin's own bug on this input
            raise PluginError(f"{label} raised {type(exc).__name__}: {exc}") from exc
    return call


def as_rgb(image: object, source: str = "") -> np.ndarray:
    """`image` as H x W x 3 uint8 RGB; grey is repeated to three channels, RGBA loses its alpha."""
    name = f"image '{source}'" if source else "image"
    if not isinstance(image, np.ndarray):
        raise InputError(f"{name}: got a {type(image).__name__}; expected {EXPECTED_IMAGE}")
    shape = "x".join(map(str, image.shape)) or "scalar"
    if image.dtype != np.uint8:
        raise InputError(f"{name}: got dtype {image.dtype} (shape {shape}); expected {EXPECTED_IMAGE}")
    if image.size == 0 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise InputError(f"{name}: got shape {shape}; expected {EXPECTED_IMAGE}")
    if image.ndim == 2 or image.shape[2] == 1:
        return np.repeat(image.reshape(image.shape[0], image.shape[1], 1), 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """H x W x 3 uint8 -> size = (height, width); area averaging when shrinking, bilinear when enlarging."""
    height, width = size
    if image.shape[:2] == (height, width):
        return image
    shrink = height * width < image.shape[0] * image.shape[1]
    return cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


class FeatureExtractor:
    """The per-frame stage: ``extractor(image, source) -> Extraction``.

    `image_size` is (height, width) as in the config's ``image_size``. `parallel`: run a
    subsampler that needs no features in a worker thread beside the backbone (True),
    never (False), or when a core is free for it (None, see the module doc). Call `close`
    (or use the extractor as a context manager) to stop that thread.
    """

    def __init__(self, backbone: Backbone, subsampler: Subsampler, image_size: tuple[int, int] = (224, 224),
                 parallel: bool | None = None):
        self.backbone, self.subsampler = backbone, subsampler
        self.image_size = (int(image_size[0]), int(image_size[1]))
        if parallel is None:
            on_cpu = backbone.context.device.type == "cpu"
            parallel = not on_cpu or torch.get_num_threads() < (os.cpu_count() or 1)
        beside = parallel and not subsampler.needs_features
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="subsampler", initializer=one_torch_thread) \
            if beside else None
        self._extract = guarded(plugin_label("backbone", backbone), backbone.extract)
        self._segment = guarded(plugin_label("subsampler", subsampler), subsampler.segment)

    def __call__(self, image: np.ndarray, source: str = "") -> Extraction:
        return self.finish(self.begin(image, source))

    def begin(self, image: np.ndarray, source: str = "") -> Begun:
        """The first half of a frame: resize and backbone (the subsampler starts beside it where it may)."""
        start = time.perf_counter()
        resized = resize(as_rgb(image, source), self.image_size)
        timings = {"resize": _ms(start)}
        beside = self._worker.submit(_timed, self._segment, resized, None) if self._worker is not None else None
        features, timings["backbone"] = _timed(self._extract, resized)
        return Begun(resized, features, timings, beside, start)

    def finish(self, begun: Begun) -> Extraction:
        """The second half: subsampler (unless it ran beside the backbone), checks, pooling.

        Needs no more than one core and may run in another thread than `begin` (the replay
        takes its training steps meanwhile).
        """
        resized, features, timings = begun.image, begun.features, begun.timings
        if begun.beside is not None:
            labels, timings["subsampler"] = begun.beside.result()
            self._check_features(features)
        else:
            self._check_features(features)
            labels, timings["subsampler"] = _timed(
                self._segment, resized, features if self.subsampler.needs_features else None)
        self._check_segments(labels)
        start = time.perf_counter()
        segments = Segments(map=labels, embeddings=segment_means(features.dense, labels))
        timings["pooling"] = _ms(start)
        timings["total"] = _ms(begun.start)
        return Extraction(resized, features, segments, timings)

    def close(self) -> None:
        if self._worker is not None:
            self._worker.shutdown()

    def __enter__(self) -> FeatureExtractor:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _check_features(self, features: object) -> None:
        plugin = plugin_label("backbone", self.backbone)
        expected = f"Features with dense float32 {self.backbone.dim} x h x w (its declared dim E={self.backbone.dim})"
        if not isinstance(features, Features):
            raise PluginError(f"{plugin} returned a {type(features).__name__}; expected {expected}")
        dense = features.dense
        if not isinstance(dense, torch.Tensor) or dense.dtype != torch.float32 or dense.ndim != 3 \
                or dense.shape[0] != self.backbone.dim or 0 in dense.shape:
            seen = f"{dense.dtype} tensor of shape {list(dense.shape)}" if isinstance(dense, torch.Tensor) \
                else type(dense).__name__
            raise PluginError(f"{plugin} returned dense features as a {seen}; expected {expected}")
        if not bool(torch.isfinite(dense).all()):
            raise PluginError(f"{plugin} returned non-finite (NaN or inf) features; expected finite values")
        if not (isinstance(features.stride, (int, float)) and math.isfinite(features.stride) and features.stride > 0):
            raise PluginError(f"{plugin} returned stride {features.stride!r}; expected a positive number of pixels")
        for key, extra in features.extras.items():
            if not isinstance(extra, torch.Tensor) or extra.ndim != 3 or extra.shape[1:] != dense.shape[1:]:
                seen = list(extra.shape) if isinstance(extra, torch.Tensor) else type(extra).__name__
                raise PluginError(f"{plugin} returned extras['{key}'] of shape {seen}; "
                                  f"expected a C x {dense.shape[1]} x {dense.shape[2]} tensor like the features")

    def _check_segments(self, labels: object) -> None:
        plugin = plugin_label("subsampler", self.subsampler)
        H, W = self.image_size
        expected = f"an int64 tensor of shape [{H}, {W}] with ids 0..N-1 (each used) and -1 for no segment"
        if not isinstance(labels, torch.Tensor) or labels.dtype != torch.int64 or tuple(labels.shape) != (H, W):
            seen = f"{labels.dtype} tensor of shape {list(labels.shape)}" if isinstance(labels, torch.Tensor) \
                else type(labels).__name__
            raise PluginError(f"{plugin} returned a {seen}; expected {expected}")
        ids = labels[labels >= 0]
        if ids.numel() == 0 or int(labels.min()) < -1:
            raise PluginError(
                f"{plugin} returned ids from {int(labels.min())} to {int(labels.max())}; expected {expected}")
        used = torch.bincount(ids)
        if bool((used == 0).any()):
            gaps = torch.nonzero(used == 0).flatten()[:5].tolist()
            raise PluginError(
                f"{plugin} returned ids up to {len(used) - 1} but no pixel has ids {gaps}; expected {expected}")


@contextmanager
def torch_threads(n: int):
    """Run the block with n torch threads, then restore the count."""
    before = torch.get_num_threads()
    if before == n:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def one_torch_thread() -> None:
    """Initializer of a worker thread that runs torch ops. A new thread takes torch's thread
    count at its first op from what the process last set (the replay's training toggles
    it), so without this its count, and with it the last bits of what it computes, would
    vary from run to run."""
    torch.get_num_threads()  # that first-op initialisation, now
    torch.set_num_threads(1)


def _timed(fn, *args):
    start = time.perf_counter()
    return fn(*args), _ms(start)


def _ms(start: float) -> float:
    return (time.perf_counter() - start) * 1000
