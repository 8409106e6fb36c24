"""Pixel-wise inference (paper Sec. 3.2.3): the network on every pixel's upsampled feature.

"Every pixel" is every pixel of the segment map (the image as the backbone saw it, e.g.
224 x 224); the two maps are then resized (bilinear) to the original image size.

The naive way upsamples the features (bilinear, align_corners=False) to E x H x W and
runs the network per pixel. The fast way (default) gives the same numbers without that
tensor, because bilinear upsampling is linear and every bilinear weight set sums to 1:

- layer 1 is linear: up(W1 F + b1) = W1 up(F) + b1, so it runs on the feature cells
  and only its (smaller) output is upsampled; the rest of the trunk runs per pixel;
- reconstruction error ||r - f||^2 = ||r||^2 - 2 r.f + ||f||^2 with r = Wr z + br:
  ||r||^2 is a quadratic form of the bottleneck z; r.f = z . up(Wr^T F) + up(br . F);
  and ||f||^2 of a bilinear mix of four cells needs only the dot products of each cell
  with its right, lower and diagonal neighbours, computed once on the cell grid.

With `nearest` novelty (a distance to remembered walked segments, which no linear trick
carries through the minimum) the fast way measures it per feature cell and interpolates
it bilinearly to the pixels; the naive way measures every pixel's upsampled feature.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from wvn_plugins import InferenceMode, Params, Prediction, bilinear_taps, hookimpl, interpolation_matrix

from .segment import to_prediction


def squared_norm_upsampled(f: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """||up(f)||^2 per pixel (H x W) for f = E x h x w, from dot products of neighbouring cells.

    A pixel mixes cells (y0, x0), (y0, x1), (y1, x0), (y1, x1) with weights a c, a d, b c,
    b d. Its squared norm is a^2 S(y0) + b^2 S(y1) + 2 a b C(y0), where S is the
    squared norm of the horizontal mix within a cell row and C the dot product of the
    horizontal mixes of two adjacent rows; both live on the small h x W grid.
    """
    E, h, w = f.shape
    (H, W), device = size, f.device
    padded = F.pad(f[None], (0, 1, 0, 1), mode="replicate")[0]  # a border cell is its own neighbour
    right, down, diagonal = padded[:, :h, 1:], padded[:, 1:, :w], padded[:, 1:, 1:]
    norm, across = (f * f).sum(0), (f * right).sum(0)
    below, diagonals = (f * down).sum(0), (f * diagonal).sum(0) + (right * down).sum(0)
    x0, x1, wx = bilinear_taps(W, w, device)
    c, d = 1 - wx, wx
    row_norm = c**2 * norm[:, x0] + d**2 * norm[:, x1] + 2 * c * d * across[:, x0]  # h x W
    row_dot = c**2 * below[:, x0] + d**2 * below[:, x1] + c * d * diagonals[:, x0]  # rows y and y+1
    y0, y1, wy = bilinear_taps(H, h, device)
    a, b = (1 - wy)[:, None], wy[:, None]
    return a**2 * row_norm[y0] + b**2 * row_norm[y1] + 2 * a * b * row_dot[y0]


@lru_cache(maxsize=16)
def row_groups(out_size: int, in_size: int, device: torch.device) -> list[tuple[int, int, int, int]]:
    """Runs of output rows that mix the same two cell rows: (first row, rows, upper cell row, lower cell row)."""
    lower, upper, _ = bilinear_taps(out_size, in_size, device)
    pairs, counts = torch.unique_consecutive(torch.stack([lower, upper], 1), dim=0, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    return [(int(s), int(n), int(a), int(b)) for s, n, (a, b) in zip(starts, counts, pairs.tolist())]


def score_fast(model, f: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """Traversability and confidence (H x W) of every pixel's upsampled feature, without upsampling f."""
    E, h, w = f.shape
    H, W = size
    cells = f.reshape(E, h * w).T  # (h*w) x E
    first, *rest = model.trunk
    Wr, br = model.reco_head.weight, model.reco_head.bias  # reconstruction r = Wr z + br
    # Per cell: layer 1, and Wr^T f, br . f for r . f; mixed along x here (h x W*C), along y per
    # run of rows below, so no H x W x C tensor exists whole (and reused buffers avoid page faults).
    per_cell = torch.cat([F.linear(cells, first.weight, first.bias), cells @ Wr, cells @ br[:, None]], dim=1)
    C, k = first.out_features, Wr.shape[1]
    mixed_x = (interpolation_matrix(W, w, f.device) @ per_cell.view(h, w, -1)).view(h, -1)
    gram, twice_rb, rb_rb = Wr.T @ Wr, 2 * (Wr.T @ br), br @ br  # ||r||^2 = z.Gz + 2 (Wr^T br).z + br.br
    groups = row_groups(H, h, f.device)
    _, _, wy = bilinear_taps(H, h, f.device)
    band = torch.empty(max(n for _, n, _, _ in groups), mixed_x.shape[1], device=f.device)
    step = torch.empty(mixed_x.shape[1], device=f.device)
    logit, reco = torch.empty(H * W, device=f.device), torch.empty(H * W, device=f.device)
    for top, n, a, b in groups:
        mixed = torch.addcmul(mixed_x[a], wy[top:top + n, None], torch.sub(mixed_x[b], mixed_x[a], out=step),
                              out=band[:n]).view(n * W, -1)
        z, projected = mixed[:, :C], mixed[:, C:]
        for layer in rest:  # ReLU / Linear pairs; z ends as the bottleneck, (n*W) x k
            z = torch.relu_(z) if isinstance(layer, nn.ReLU) else layer(z)
        pixels = slice(top * W, (top + n) * W)
        logit[pixels] = model.trav_head(z).squeeze(1)
        r_dot_f = (z * projected[:, :k]).sum(1) + projected[:, k]
        reco[pixels] = (z * (z @ gram)).sum(1) + z @ twice_rb + rb_rb - 2 * r_dot_f  # ||r||^2 - 2 r.f
    if model.novelty_kind == "nearest":
        per_cell = model.nearest_distance(cells).view(1, 1, h, w)
        novelty = F.interpolate(per_cell, size=size, mode="bilinear", align_corners=False)[0, 0]
    else:
        novelty = ((reco.view(size) + squared_norm_upsampled(f, size)) / E).clamp_min(0)
    return torch.sigmoid(logit).view(size), model.confidence(novelty)


def score_naive(model, f: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference: upsample f to E x H x W (torch's bilinear) and score every pixel."""
    up = F.interpolate(f[None], size=size, mode="bilinear", align_corners=False)[0]
    trav, conf = model.score(up.flatten(1).T)
    return trav.view(size), conf.view(size)


class PixelInference(InferenceMode):
    """The network on every pixel's bilinearly upsampled feature (exact, without upsampling E channels)."""

    name = "pixel"

    class Params(Params):
        method: Literal["fast", "naive"] = Field(
            "fast", description="'fast': same result without an E x H x W tensor; 'naive': upsample, then score"
        )

    @torch.no_grad()
    def predict(self, model, features, segments, size) -> Prediction:
        device = next(model.parameters()).device
        f = features.dense.to(device=device, dtype=torch.float32)
        score = score_fast if self.params.method == "fast" else score_naive
        trav, conf = score(model, f, tuple(segments.map.shape))
        return to_prediction(torch.stack([trav, conf], dim=-1).cpu().numpy(), size)


@hookimpl
def register_inference_modes(register):
    register(PixelInference)
