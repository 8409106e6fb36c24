"""Weight-free colour and texture features at several scales: the embedded default backbone.

Per feature cell (a `stride` x `stride` block of the input):

- colour: CIE Lab averaged over the cell, and over its context (a Gaussian of
  `context_sigma` cells; 6 channels); L* weighs `lightness_weight` times a* and b*;
- orientation, per scale s in `scales` (input pixels), from the grey level (L): the
  structure tensor's orientation weighted by its coherence (2 channels: grass blades are
  vertical, bricks have horizontal and vertical edges, gravel none);
- energy, per scale in `energy_scales` (the finest by default): the structure tensor's
  gradient energy and the blob energy of a difference of Gaussians (log; 2 channels: mud
  is the path's gravel, smoothed by water).

Energies at coarser scales are left out by default: on the ground they grow with the
viewing distance (perspective squeezes the terrain's shading and far clutter into them),
so a network trained on footprints a few metres ahead learns that near-looking ground is
traversable and marks the same ground farther away as not; the fine scale's energies
barely move with distance (docs/features.md, "multiscale and viewing distance").

Textures are measured at full resolution and pooled over the cell only (over a Gaussian of
the scale where that is coarser than the cell): the segments average cells anyway, and
wider windows (1.5-2 cells, before) spread an obstacle's edges onto the ground beside it,
which then looked unfamiliar and was scored down in a ring around every trunk and bush.
Every channel is mapped to roughly [-1, 1] (L*: times its weight) by fixed constants, the
same for every image, so that features of one terrain stay put from frame to frame (a
per-image normalisation would move them).

`chroma: ratio` divides a* and b* by L* + 16 (= 116 Y^(1/3), Y the luminance): what is
left are ratios of cube roots of X, Y, Z, unchanged when the light scales them, so
grass in a brighter spot keeps its colour; L* still carries brightness, which tells mud
(the path's hue, darker) from the path. The `offline` preset uses it. `texture: contrast`
measures the textures on log(L* + 16) in the same spirit: its gradients are unchanged when
the light scales the image (not in a preset). What each choice did on the simulated
demonstrations (benchmarks/quality.py) is in docs/features.md.
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from pydantic import Field, PositiveFloat

from wvn_plugins import Backbone, Features, Params, hookimpl

# torch is imported where it is used: `wvn plugins` and `wvn config` import this module and need none.

EPS = 1e-4  # energy floor (grey levels in [0, 1]): below it a region counts as flat
LAB_CENTRE, LAB_SPAN = np.float32([50, 0, 0]), np.float32(50)  # Lab to about [-1, 1]
LOG_CENTRE, LOG_SPAN = -2.5, 1.5  # log10 energies of textures lie in about -4..-1
MID = 66.0  # L* + 16 at L* = 50: 'ratio' chroma there equals 'lab' chroma


class MultiscaleBackbone(Backbone):
    """Lab colour, texture orientation per scale, texture energies at the finest; no weights."""

    name = "multiscale"

    class Params(Params):
        stride: int = Field(4, ge=1, le=32, description="input pixels per feature cell")
        scales: list[PositiveFloat] = Field(
            [1.0, 2.0, 4.0], min_length=1, description="texture orientation scales (Gaussian sigma in input pixels)"
        )
        energy_scales: list[PositiveFloat] = Field(
            [1.0], description="gradient and blob energy scales (sigma in input pixels); coarse ones vary with distance"
        )
        chroma: Literal["lab", "ratio"] = Field(
            "lab", description="colour channels: 'lab' a*, b*; 'ratio' a*, b* / (L* + 16), unchanged by the light's intensity"
        )
        texture: Literal["lightness", "contrast"] = Field(
            "lightness", description="textures of L* ('lightness'), or of log(L* + 16) ('contrast'): the light's "
            "intensity scales L* + 16, so its log's gradients are unchanged by it"
        )
        context_sigma: PositiveFloat = Field(3.0, description="the colour's context: a Gaussian of this sigma in feature cells")
        lightness_weight: PositiveFloat = Field(
            1.5, description="scale of the L* channels against chroma and texture (mud is the path's hue, darker)"
        )

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.dim = 6 + 2 * len(self.params.scales) + 2 * len(self.params.energy_scales)

    def extract(self, image: np.ndarray) -> Features:
        H, W = image.shape[:2]
        s = self.params.stride
        grid = (max(1, round(W / s)), max(1, round(H / s)))  # cv2: (w, h)

        def pool(x: np.ndarray, sigma: float) -> np.ndarray:
            """Average over the cell, then, for a `sigma` (input pixels) wider than the cell, a Gaussian on the cell grid."""
            cells = cv2.resize(x, grid, interpolation=cv2.INTER_AREA)
            return cv2.GaussianBlur(cells, (0, 0), sigma / s) if sigma > s else cells

        lab = cv2.cvtColor(image.astype(np.float32) / 255, cv2.COLOR_RGB2LAB)  # L 0..100, a and b about -100..100
        # textures are measured on the lightness, or on its log ('contrast': scaled to L* / 100's gradients at L* = 50)
        grey = np.log(lab[..., 0] + 16) * (MID / 100) if self.params.texture == "contrast" else lab[..., 0] / 100
        colour = (lab - LAB_CENTRE) / LAB_SPAN
        if self.params.chroma == "ratio":
            colour[..., 1:] = lab[..., 1:] / ((lab[..., :1] + 16) / (MID / LAB_SPAN))
        colour[..., 0] *= self.params.lightness_weight
        cells = cv2.resize(colour, grid, interpolation=cv2.INTER_AREA)
        around = cv2.GaussianBlur(cells, (0, 0), self.params.context_sigma)
        channels = [*cv2.split(cells), *cv2.split(around)]
        texture = {}

        def at(scale: float):
            """Blurred grey level, pooled structure tensor (jxx, jxy, jyy) and pooling window at one scale."""
            if scale not in texture:
                smooth = cv2.GaussianBlur(grey, (0, 0), scale)
                # Sobel / 8 is the per-pixel derivative; times sigma makes energies comparable across scales.
                gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3) * (scale / 8)
                gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3) * (scale / 8)
                # Pooled over the cell (wider only for a scale coarser than it): segments average
                # cells anyway, and a wider window spread an obstacle's edges onto the ground beside it.
                texture[scale] = smooth, *(pool(g, scale) for g in (gx * gx, gx * gy, gy * gy))
            return texture[scale]

        for scale in self.params.scales:
            _, jxx, jxy, jyy = at(scale)
            energy = jxx + jyy + EPS
            channels += [(jxx - jyy) / energy, 2 * jxy / energy]
        for scale in self.params.energy_scales:
            smooth, jxx, _, jyy = at(scale)
            blob = pool((smooth - cv2.GaussianBlur(grey, (0, 0), 2 * scale)) ** 2, scale) + EPS
            channels += [_log(jxx + jyy + EPS), _log(blob)]
        import torch

        dense = torch.from_numpy(np.stack(channels).astype(np.float32)).to(self.context.device)
        return Features(dense=dense, stride=H / dense.shape[1])


def _log(energy: np.ndarray) -> np.ndarray:
    return (np.log10(energy) - LOG_CENTRE) / LOG_SPAN


@hookimpl
def register_backbones(register):
    register(MultiscaleBackbone)
