"""The fast and the naive scoring of every pixel's upsampled feature, for `pixel` (pixel.py
says why the fast one is exact).

Apart from the plugin class so that listing plugins (`wvn plugins`) imports no torch.
"""

from __future__ import annotations

from functools import lru_cache

import torch
import torch.nn.functional as F
from torch import nn

from wvn_plugins import bilinear_taps, interpolation_matrix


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
    if model.novelty_kind == "nearest":  # the cells as novelty compares them (with `centre`: less their mean)
        per_cell = model.nearest_distance(model.as_compared(cells)).view(1, 1, h, w)
        novelty = F.interpolate(per_cell, size=size, mode="bilinear", align_corners=False)[0, 0]
    else:
        novelty = ((reco.view(size) + squared_norm_upsampled(f, size)) / E).clamp_min(0)
    confidence = model.confidence(novelty)
    return model.published(torch.sigmoid(logit).view(size), confidence), confidence


def score_naive(model, f: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference: upsample f to E x H x W (torch's bilinear) and score every pixel."""
    up = F.interpolate(f[None], size=size, mode="bilinear", align_corners=False)[0]
    trav, conf = model.score(up.flatten(1).T)
    return trav.view(size), conf.view(size)
