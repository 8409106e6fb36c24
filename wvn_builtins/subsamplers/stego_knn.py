"""Per-image k-means on the features (paper Sec. 3.2.2, "STEGO"): exactly k segments per image.

WVN replaces STEGO's dataset-wide cluster prototypes by k prototypes found in each image:
k-means with cosine similarity (on L2-normalised vectors) over the feature cells,
k-means++ seeding from a generator seeded with `Context.seed` (the same features give the
same segments). A cluster that runs empty is re-seeded with the worst-fitting cell of a
cluster that can spare one, so every image gets exactly k non-empty segments.

The release's k-means (STEGO's `KMeans`, kept for the whole run) differs in three ways,
each a parameter: it starts every image from k random cells of the first image
(``init: first_image``: its first start is never replaced), its centres are the plain
means of the codes (``centres: mean``; spherical k-means normalises the mean of the unit
vectors), and it stops when the summed centre shift squared falls below 1e-3 or after
100 iterations (``tolerance: 0.001``, ``iterations: 100``).

Each pixel then joins the centre most similar to its bilinearly upsampled feature, as in
the authors' release. Similarity is linear in the feature and a pixel's norm does not
change which centre wins, so this is the bilinear upsampling of the k low-resolution
similarity maps: no E x H x W tensor is formed. Should a cluster win no pixel that way
(a thin one), its cells' pixels are given back to it (nearest upsampling).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import Field

from wvn_plugins import Features, InputError, Params, Subsampler, hookimpl

if TYPE_CHECKING:  # torch is imported where it is used: `wvn plugins` and `wvn config` need none
    import torch


class StegoKnnSubsampler(Subsampler):
    """Per-image cosine k-means on STEGO codes (or any features): exactly k segments, seeded."""

    name = "stego_knn"
    needs_features = True

    class Params(Params):
        k: int = Field(20, ge=1, description="segments per image")
        iterations: int = Field(20, ge=1, description="maximum k-means iterations")
        input: Literal["auto", "dense"] = Field(
            "auto", description="'auto': the backbone's extras['codes'] if it has them (stego), else its features"
        )
        init: Literal["kmeans++", "first_image"] = Field(
            "kmeans++", description="'kmeans++' on each image; 'first_image': k random cells of the first image "
            "start every image's k-means (release)"
        )
        centres: Literal["spherical", "mean"] = Field(
            "spherical", description="'spherical': normalised mean of the unit vectors; 'mean': mean of the codes (release)"
        )
        tolerance: float | None = Field(
            None, gt=0, description="also stop when the summed centre shift, squared, is below this (release: 0.001); "
            "null: only when no assignment changes"
        )

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self._start: torch.Tensor | None = None  # init: first_image: the first image's random cells

    def segment(self, image: np.ndarray, features: Features) -> torch.Tensor:
        import torch
        import torch.nn.functional as F

        from wvn_plugins import upsample

        from .kmeans import kmeans_cosine

        x = features.extras.get("codes") if self.params.input == "auto" else None
        x = features.dense if x is None else x
        E, h, w = x.shape
        k = self.params.k
        if h * w < k:
            raise InputError(
                f"stego_knn: k = {k} segments asked of a feature map of {h} x {w} = {h * w} cells; "
                "lower subsampler.params.k or use a backbone with a finer stride"
            )
        flat = x.reshape(E, h * w).float()
        generator = torch.Generator(device=flat.device).manual_seed(self.context.seed)
        p = self.params
        if p.init == "first_image" and self._start is None:
            cells = torch.randperm(h * w, generator=generator, device=flat.device)[:k]
            self._start = flat.T[cells].cpu()
        if self._start is not None and self._start.shape != (k, E):
            raise InputError(f"stego_knn: init 'first_image' kept {tuple(self._start.shape)} centres but this image "
                             f"has {E}-dimensional codes for k = {k}; every image must come from the same backbone")
        start = self._start if p.init == "first_image" else None
        centres, assign = kmeans_cosine(flat.T, k, p.iterations, generator, start=start, centres=p.centres,
                                        tolerance=p.tolerance)
        H, W = image.shape[:2]
        labels = upsample((centres @ flat).view(k, h, w), (H, W)).max(0).indices
        present = torch.bincount(labels.flatten(), minlength=k) > 0
        if not bool(present.all()):
            cells = F.interpolate(assign.view(1, 1, h, w).float(), size=(H, W), mode="nearest")[0, 0].long()
            while not bool(present.all()):  # a restored cluster keeps its pixels: at most k rounds
                restore = ~present[cells]
                labels[restore] = cells[restore]
                present = torch.bincount(labels.flatten(), minlength=k) > 0
        return labels.cpu()

    def state_dict(self) -> dict:
        return {"start": None if self._start is None else self._start.clone()}

    def load_state_dict(self, state: dict) -> None:
        self._start = state.get("start")


@hookimpl
def register_subsamplers(register):
    register(StegoKnnSubsampler)
