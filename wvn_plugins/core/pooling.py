"""Per-segment mean embeddings (docs/features.md) without materialising upsampled features.

The mean: the dense features (E x h x w) are upsampled bilinearly (align_corners=False) to
the segment map's size H x W and averaged per segment. Bilinear upsampling is linear,
so each segment's sum is a fixed mix of the feature cells: every pixel adds its four
bilinear corner weights to its segment's row of an N x (h*w) matrix, and one matmul
with the features gives all sums. This equals the naive mean over
``F.interpolate(...)`` to float precision, at a fraction of its time and memory
(the naive path writes E x H x W floats: 77 MB for E=384 at 224 x 224).
"""

from __future__ import annotations

from functools import lru_cache

import torch

from .errors import InputError


@lru_cache(maxsize=16)
def bilinear_taps(out_size: int, in_size: int, device: torch.device = torch.device("cpu")):
    """The two source cells and weights of each output index, as torch's bilinear upsampling picks them.

    align_corners=False: src = (dst + 0.5) * in/out - 0.5, clamped at 0; the upper cell
    is clamped at the border. Returns (lower index, upper index, upper weight), each of
    length `out_size`.
    """
    src = ((torch.arange(out_size, device=device, dtype=torch.float64) + 0.5) * (in_size / out_size) - 0.5).clamp_min(0)
    lower = src.floor().long().clamp_max(in_size - 1)
    upper = (lower + 1).clamp_max(in_size - 1)
    return lower, upper, (src - lower).float()


@lru_cache(maxsize=16)
def interpolation_matrix(out_size: int, in_size: int, device: torch.device = torch.device("cpu")) -> torch.Tensor:
    """out x in matrix of the 1-D bilinear weights: upsampling a channel X is R_H X R_W^T."""
    lower, upper, weight = bilinear_taps(out_size, in_size, device)
    matrix = torch.zeros(out_size, in_size, device=device)
    rows = torch.arange(out_size, device=device)
    matrix.index_put_((rows, lower), 1 - weight, accumulate=True)
    matrix.index_put_((rows, upper), weight, accumulate=True)
    return matrix


def upsample(x: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """C x h x w -> C x H x W, equal to F.interpolate(bilinear, align_corners=False), as two small matmuls."""
    (H, W), (h, w) = size, x.shape[1:]
    return interpolation_matrix(H, h, x.device) @ x @ interpolation_matrix(W, w, x.device).T


@lru_cache(maxsize=16)
def bilinear_corners(size: tuple[int, int], grid: tuple[int, int], device: torch.device = torch.device("cpu")):
    """The four corner cells (flat indices into the h x w grid) and weights of every pixel.

    Returns a 4 x H x W int64 tensor of cell indices and a 4 x H x W float32 tensor of
    weights, corners ordered top-left, top-right, bottom-left, bottom-right.
    """
    (H, W), (h, w) = size, grid
    y0, y1, wy = bilinear_taps(H, h, device)
    x0, x1, wx = bilinear_taps(W, w, device)
    cells = [ya[:, None] * w + xb[None, :] for ya in (y0, y1) for xb in (x0, x1)]
    weights = [a[:, None] * b[None, :] for a in (1 - wy, wy) for b in (1 - wx, wx)]
    return torch.stack(cells), torch.stack(weights)


def segment_means(features: torch.Tensor, segment_map: torch.Tensor) -> torch.Tensor:
    """Mean of the bilinearly upsampled `features` (E x h x w) over each segment of `segment_map`.

    `segment_map` is H x W int64 with ids 0..N-1 (each id present) and -1 for pixels in
    no segment. Returns N x E float32 on the features' device.
    """
    E, h, w = features.shape
    labels = segment_map.to(features.device)
    cells, weights = bilinear_corners(tuple(labels.shape), (h, w), features.device)
    labels, cells, weights = labels.flatten(), cells.flatten(1), weights.flatten(1)
    if bool((labels < 0).any()):  # keep only the pixels in a segment (random: a few hundred)
        inside = torch.nonzero(labels >= 0).flatten()
        if inside.numel() == 0:
            raise InputError(f"segment map of shape {list(segment_map.shape)} has no segment (every pixel is -1)")
        labels, cells, weights = labels[inside], cells[:, inside], weights[:, inside]
    n = int(labels.max()) + 1
    counts = torch.bincount(labels, minlength=n)
    if bool((counts == 0).any()):
        missing = torch.nonzero(counts == 0).flatten()[:5].tolist()
        raise InputError(f"segment map ids must be 0..{n - 1} with every id present; ids {missing} have no pixel")
    mix = torch.zeros(n * h * w, device=features.device, dtype=torch.float32)
    mix.index_add_(0, (cells + labels * (h * w)).flatten(), weights.flatten())
    sums = mix.view(n, h * w) @ features.reshape(E, h * w).float().T
    return sums / counts[:, None].float()
