"""DINO ViT patch features through timm (paper Sec. 3.2.1; Caron et al. 2021).

Features are the patch tokens of the last block after the final LayerNorm, E x h x w
with h = H / patch. Weights come from the Hugging Face hub (timm's copy of the official
DINO weights), from a local file (the official DINO ``.pth`` files, DINO's full
training checkpoints, or timm's ``.safetensors``/``.bin`` files), or are random
(``none``, for tests). Files are read without running code (`wvn_plugins.plugin.weights`).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import Field

from wvn_plugins import Backbone, Features, Params, hookimpl

ViTModel = Literal[
    "vit_small_patch8_224.dino",
    "vit_small_patch16_224.dino",
    "vit_base_patch8_224.dino",
    "vit_base_patch16_224.dino",
]
WEIGHTS_HELP = "'hub' (download once from the Hugging Face hub), a local weights file, or 'none' (random, for tests)"


class DinoBackbone(Backbone):
    """DINO ViT patch features (timm): E=384 (ViT-S) or 768 (ViT-B), stride = patch size."""

    name = "dino"

    class Params(Params):
        model: ViTModel = Field("vit_small_patch8_224.dino", description="timm DINO ViT; patch 8 or 16")
        weights: str = Field("hub", min_length=1, description=WEIGHTS_HELP)

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        from .vit import DinoFeatures, build_vit  # torch and timm: only once a dino is built

        self.net = DinoFeatures(build_vit(self.params.model, self.params.weights, self.name)).to(self.context.device)
        self.dim = self.net.vit.embed_dim

    def extract(self, image: np.ndarray) -> Features:
        dense = self.net(image)  # without gradients (DinoFeatures.forward)
        return Features(dense=dense, stride=image.shape[0] / dense.shape[1])

    def extract_batch(self, images: list[np.ndarray]) -> list[Features]:
        dense = self.net(np.stack(images))
        return [Features(dense=d.contiguous(), stride=images[0].shape[0] / d.shape[1]) for d in dense]


@hookimpl
def register_backbones(register):
    register(DinoBackbone)
