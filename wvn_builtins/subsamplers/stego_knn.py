"""Per-image k-means on the features (paper Sec. 3.2.2, "STEGO"): exactly k segments per image.

WVN replaces STEGO's dataset-wide cluster prototypes by k prototypes found in each image:
k-means with cosine similarity (on L2-normalised vectors) over the feature cells,
k-means++ seeding from a generator seeded with `Context.seed` (the same features give the
same segments). A cluster that runs empty is re-seeded with the worst-fitting cell of a
cluster that can spare one, so every image gets exactly k non-empty segments.

Each pixel then joins the centre most similar to its bilinearly upsampled feature, as in
the authors' release. Similarity is linear in the feature and a pixel's norm does not
change which centre wins, so this is the bilinear upsampling of the k low-resolution
similarity maps: no E x H x W tensor is formed. Should a cluster win no pixel that way
(a thin one), its cells' pixels are given back to it (nearest upsampling).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field

from wvn_plugins import Features, InputError, Params, Subsampler, hookimpl, upsample


def kmeans_pp(points: torch.Tensor, k: int, generator: torch.Generator) -> torch.Tensor:
    """k-means++ seeding on unit vectors with cosine distance: k x E centres."""
    P = points.shape[0]
    first = torch.randint(P, (1,), generator=generator, device=points.device)
    centres = [points[first[0]]]
    distance = (1 - points @ centres[0]).clamp_min(0)
    for _ in range(k - 1):
        weights = distance**2
        if float(weights.sum()) == 0:  # every cell already coincides with a centre
            weights = torch.ones_like(weights)
        pick = torch.multinomial(weights, 1, generator=generator)[0]
        centres.append(points[pick])
        distance = torch.minimum(distance, (1 - points @ points[pick]).clamp_min(0))
    return torch.stack(centres)


def fill_empty(assign: torch.Tensor, similarity: torch.Tensor, k: int) -> torch.Tensor:
    """Give every empty cluster the worst-fitting cell of a cluster with more than one."""
    counts = torch.bincount(assign, minlength=k)
    empty = torch.nonzero(counts == 0).flatten().tolist()
    if not empty:
        return assign
    assign = assign.clone()
    fit = similarity.gather(1, assign[:, None]).squeeze(1)
    candidates = iter(torch.argsort(fit).tolist())  # worst fit first
    for cluster in empty:
        cell = next(c for c in candidates if counts[assign[c]] > 1)
        counts[assign[cell]] -= 1
        assign[cell] = cluster
        counts[cluster] = 1
    return assign


def kmeans_cosine(points: torch.Tensor, k: int, iterations: int, generator: torch.Generator):
    """Cluster unit vectors (P x E): (k x E unit centres, P cluster ids with every id used)."""
    centres = kmeans_pp(points, k, generator)
    assign = None
    for _ in range(iterations):
        similarity = points @ centres.T
        new = fill_empty(similarity.argmax(1), similarity, k)
        if assign is not None and torch.equal(new, assign):
            break
        assign = new
        centres = F.normalize(torch.zeros_like(centres).index_add_(0, assign, points), dim=1)
    return centres, assign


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

    def segment(self, image: np.ndarray, features: Features) -> torch.Tensor:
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
        centres, assign = kmeans_cosine(F.normalize(flat.T, dim=1), k, self.params.iterations, generator)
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


@hookimpl
def register_subsamplers(register):
    register(StegoKnnSubsampler)
