"""Random single pixels (paper Sec. 3.2.2, "Random"): `n` one-pixel segments per image.

The pixels are drawn anew for every image from one generator seeded with the run's
seed (`Context.seed`), so a replay draws the same pixels frame by frame. Every other
pixel is -1 (in no segment).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field

from wvn_plugins import InputError, Params, Subsampler, hookimpl

if TYPE_CHECKING:  # torch is imported where it is used: `wvn plugins` and `wvn config` need none
    import torch


class RandomSubsampler(Subsampler):
    """n random single pixels per image (seeded), every other pixel in no segment (-1)."""

    name = "random"
    needs_features = False

    class Params(Params):
        n: int = Field(100, ge=1, description="pixels drawn per image")

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        import torch

        self.generator = torch.Generator().manual_seed(self.context.seed)

    def segment(self, image: np.ndarray, features=None) -> torch.Tensor:
        import torch

        H, W = image.shape[:2]
        if self.params.n > H * W:
            raise InputError(
                f"random: n = {self.params.n} pixels asked of an image of {H} x {W} = {H * W}; "
                "lower subsampler.params.n or raise image_size"
            )
        labels = torch.full((H * W,), -1, dtype=torch.int64)
        labels[torch.randperm(H * W, generator=self.generator)[: self.params.n]] = torch.arange(self.params.n)
        return labels.view(H, W)


@hookimpl
def register_subsamplers(register):
    register(RandomSubsampler)
