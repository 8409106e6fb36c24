"""SLIC superpixels (scikit-image; Achanta et al. 2012): about `n_segments` segments per image.

Clustering runs in CIE Lab (converted by OpenCV: the same Lab as scikit-image's, and
faster) on the image shrunk by `downscale` (default 2); labels are then upsampled (nearest) and
renumbered 0..N-1. Half resolution is faster and, on scenes of the simulator's terrains,
no less pure (docs/features.md has the measurements); boundaries land within 2 pixels
of 224, finer than any backbone's feature stride.
It ignores the features, so the runtime may run it beside the backbone, and depends on the
image alone, so the feature cache may keep its segments.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np
from pydantic import Field
from skimage.segmentation import slic

from wvn_plugins import Params, Subsampler, hookimpl

if TYPE_CHECKING:  # torch is imported where it is used: `wvn plugins` and `wvn config` need none
    import torch


class SlicSubsampler(Subsampler):
    """scikit-image SLIC superpixels in Lab, ~n_segments per image, ids renumbered 0..N-1."""

    name = "slic"
    needs_features = False
    cacheable = True  # a function of the image and the params: the feature cache may keep its segments

    class Params(Params):
        n_segments: int = Field(100, ge=1, description="approximate number of superpixels")
        compactness: float = Field(10.0, gt=0, description="colour vs. space trade-off; higher: squarer segments")
        iterations: int = Field(10, ge=1, description="k-means iterations (scikit-image's max_num_iter)")
        downscale: int = Field(2, ge=1, le=8, description="run SLIC on the image shrunk by this factor (faster)")

    def segment(self, image: np.ndarray, features=None) -> torch.Tensor:
        H, W = image.shape[:2]
        small = image
        if self.params.downscale > 1:
            size = (max(1, W // self.params.downscale), max(1, H // self.params.downscale))
            small = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        # As scikit-image's own conversion: stretch RGB to [0, 1], then Lab. slic() rescales what it is
        # given to [0, 1]; dividing the compactness by the Lab range undoes that for the distances.
        rgb = small.astype(np.float32)
        rgb = (rgb - rgb.min()) / max(float(rgb.max() - rgb.min()), 1.0)
        lab = cv2.cvtColor(rgb, cv2.COLOR_RGB2LAB)
        span = max(float(lab.max() - lab.min()), 1e-6)
        labels = slic(lab, n_segments=self.params.n_segments, compactness=self.params.compactness / span,
                      max_num_iter=self.params.iterations, convert2lab=False, channel_axis=-1, start_label=0)
        if labels.shape != (H, W):
            labels = cv2.resize(labels.astype(np.int32), (W, H), interpolation=cv2.INTER_NEAREST)
        import torch

        present = np.bincount(labels.ravel()) > 0  # SLIC may leave ids unused: renumber consecutively
        return torch.from_numpy((np.cumsum(present) - 1)[labels].astype(np.int64))


@hookimpl
def register_subsamplers(register):
    register(SlicSubsampler)
