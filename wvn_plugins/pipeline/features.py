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

With a `FeatureCache` the backbone's features (and the segments of a cacheable subsampler
that needs no features) are looked up by the resized image's bytes before anything is
computed and stored after (`pipeline.cache`). `backbone_features` runs the backbone on
several resized images in one batch (`Backbone.extract_batch`): the replay hands the
results to `begin`.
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
from ..core.errors import PluginError
from ..plugin.boundary import check_features, check_segments, guarded, plugin_label
from ..plugin.interfaces import Backbone, Subsampler
from ..core.cache import FeatureCache
from .cache import fingerprint, image_key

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
    (or use the extractor as a context manager) to stop that thread. `cache`: the feature cache to read
    and fill (None: none).
    """

    def __init__(self, backbone: Backbone, subsampler: Subsampler, image_size: tuple[int, int] = (224, 224),
                 parallel: bool | None = None, image_resize: str = "squash", cache: FeatureCache | None = None):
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
        self._extract_batch = guarded(self._labels["backbone"], backbone.extract_batch)
        self._segment = guarded(self._labels["subsampler"], subsampler.segment)
        self.cache = cache
        # the cache keys' prefixes: what each plugin's output depends on besides the image (None: not cached)
        self._keys = {"backbone": fingerprint(backbone) if cache is not None and backbone.cacheable else None,
                      "subsampler": fingerprint(subsampler) if cache is not None and subsampler.cacheable
                      and not subsampler.needs_features else None}

    @property
    def caches_backbone(self) -> bool:
        """The cache keeps this extractor's backbone features (there is a cache and the backbone allows it)."""
        return self._keys["backbone"] is not None

    def __call__(self, image: np.ndarray, source: str = "") -> Extraction:
        return self.finish(self.begin(image, source))

    def resized(self, image: np.ndarray, source: str = "") -> tuple[np.ndarray, Box]:
        """The image as the backbone sees it (RGB, `image_size`) and the part of `image` that is."""
        rgb = as_rgb(image, source)
        region = centre_box(rgb.shape[:2], self.image_size) if self.image_resize == "crop" else whole(rgb.shape[:2])
        return resize(np.ascontiguousarray(region.of(rgb)), self.image_size), region

    def begin(self, image: np.ndarray, source: str = "", ahead: tuple[Features, float] | None = None) -> Begun:
        """The first half of a frame: resize and backbone (the subsampler starts beside it where it may).

        `ahead`: this frame's features and backbone milliseconds, computed earlier in a batch."""
        start = time.perf_counter()
        resized, region = self.resized(image, source)
        timings = {"resize": _ms(start)}
        beside = self._worker.submit(_timed, self._segments, resized, None) if self._worker is not None else None
        if ahead is not None:
            features, timings["backbone"] = ahead
        else:
            begin = time.perf_counter()
            features = self.backbone_features([resized])[0]
            timings["backbone"] = _ms(begin)
        return Begun(resized, region, features, timings, beside, start)

    def backbone_features(self, images: list[np.ndarray]) -> list[Features]:
        """The checked features of resized images: from the cache where it holds them, the others through
        the backbone (several in one `extract_batch`), then stored."""
        keys = [image_key(self._keys["backbone"], image) if self._keys["backbone"] else None for image in images]
        found = [self._cached_features(key) if key else None for key in keys]
        todo = [i for i, features in enumerate(found) if features is None]
        fresh: list = []
        if len(todo) == 1:
            fresh = [self._extract(images[todo[0]])]
        elif todo:
            fresh = self._extract_batch([images[i] for i in todo])
            if not isinstance(fresh, list) or len(fresh) != len(todo):
                raise PluginError(f"{self._labels['backbone']} returned {type(fresh).__name__} "
                                  f"{len(fresh) if isinstance(fresh, list) else ''} from extract_batch of "
                                  f"{len(todo)} images; expected a list of {len(todo)} Features")
        for i, features in zip(todo, fresh):
            check_features(self._labels["backbone"], self.backbone, features)
            found[i] = features
            if keys[i] and self.cache is not None:
                arrays = {"dense": features.dense.detach().cpu().numpy(), "stride": np.array(features.stride)}
                arrays.update({f"extra.{k}": v.detach().cpu().numpy() for k, v in features.extras.items()})
                self.cache.put(keys[i], arrays)  # type: ignore[arg-type]
        return found  # type: ignore[return-value]

    def _cached_features(self, key: str) -> Features | None:
        assert self.cache is not None
        arrays = self.cache.get(key)
        if arrays is None:
            return None
        device = self.backbone.context.device
        return Features(dense=torch.from_numpy(arrays["dense"]).to(device), stride=arrays["stride"].item(),
                        extras={k.removeprefix("extra."): torch.from_numpy(v).to(device)
                                for k, v in arrays.items() if k.startswith("extra.")})

    def _segments(self, image: np.ndarray, features: Features | None) -> torch.Tensor:
        """The subsampler's labels: from the cache when it may keep them and holds them, else computed."""
        key = image_key(self._keys["subsampler"], image) if self._keys["subsampler"] else None
        if key and self.cache is not None:
            arrays = self.cache.get(key)
            if arrays is not None:
                return torch.from_numpy(arrays["labels"])
        labels = self._segment(image, features)
        if key and self.cache is not None and isinstance(labels, torch.Tensor):
            check_segments(self._labels["subsampler"], labels, self.image_size)
            self.cache.put(key, {"labels": labels.detach().cpu().numpy()})
        return labels

    def finish(self, begun: Begun) -> Extraction:
        """The second half: subsampler (unless it ran beside the backbone), checks, pooling.

        Needs no more than one core and may run in another thread than `begin` (the replay
        takes its training steps meanwhile).
        """
        resized, features, timings = begun.image, begun.features, begun.timings
        if begun.beside is not None:
            labels, timings["subsampler"] = begun.beside.result()
        else:
            labels, timings["subsampler"] = _timed(
                self._segments, resized, features if self.subsampler.needs_features else None)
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
