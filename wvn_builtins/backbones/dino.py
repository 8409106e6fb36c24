"""DINO ViT patch features through timm (paper Sec. 3.2.1; Caron et al. 2021).

Features are the patch tokens of the last block after the final LayerNorm, E x h x w
with h = H / patch. Weights come from the Hugging Face hub (timm's copy of the official
DINO weights), from a local file (the official DINO ``.pth`` files, DINO's full
training checkpoints, or timm's ``.safetensors``/``.bin`` files), or are random
(``none``, for tests). Files are read without running code (`wvn_plugins.plugin.weights`).
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field
from torch import nn

from wvn_plugins import Backbone, Features, Params, PluginError, hookimpl, load_weights

ViTModel = Literal[
    "vit_small_patch8_224.dino",
    "vit_small_patch16_224.dino",
    "vit_base_patch8_224.dino",
    "vit_base_patch16_224.dino",
]
VIT_BY_SHAPE = {(384, 8): "vit_small_patch8_224.dino", (384, 16): "vit_small_patch16_224.dino",
                (768, 8): "vit_base_patch8_224.dino", (768, 16): "vit_base_patch16_224.dino"}
WEIGHTS_HELP = "'hub' (download once from the Hugging Face hub), a local weights file, or 'none' (random, for tests)"


def _timm():
    """timm, imported on first use: it pulls in torchvision (~1.5 s), which listing plugins does not need."""
    import timm

    return timm


def download_hint(model: str) -> str:
    """Where the official DINO weights of `model` are and which config key takes them."""
    url = _timm().models.get_pretrained_cfg(model).url
    name = url.rsplit("/", 1)[-1]
    return f"Download {name} from {url} and point the config at it: backbone.params.weights: /path/to/{name}"


def vit_state_dict(raw: object, path: Path) -> dict[str, torch.Tensor]:
    """The ViT weights in a DINO or timm file, with timm's key names.

    Accepts a plain state dict (official DINO and timm files), DINO's full training
    checkpoint (``teacher`` with ``module.backbone.`` prefixes) and wrappers holding
    ``state_dict`` or ``model``. Projection and classifier heads (``head.*``) are dropped.
    """
    for key in ("teacher", "state_dict", "model"):
        if isinstance(raw, dict) and isinstance(raw.get(key), dict):
            raw = raw[key]
            break
    if not isinstance(raw, dict) or not all(isinstance(v, torch.Tensor) for v in raw.values()):
        raise PluginError(f"weights file '{path}' holds no state dict of tensors (found {type(raw).__name__})")
    out = {}
    for key, value in raw.items():
        for prefix in ("module.", "backbone."):
            key = key.removeprefix(prefix)
        if not key.startswith("head."):
            out[key] = value
    return out


def load_vit_state(vit: nn.Module, state: dict[str, torch.Tensor], model: str, path: Path) -> None:
    """Load `state` into `vit` exactly; a file for another ViT names the model it fits."""
    own = vit.state_dict()
    wrong = [f"{k} {list(v.shape)} (model: {list(own[k].shape)})" for k, v in state.items()
             if k in own and own[k].shape != v.shape]
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    if wrong or missing or unexpected:
        found = state.get("patch_embed.proj.weight")
        fits = VIT_BY_SHAPE.get((found.shape[0], found.shape[-1])) if found is not None and found.ndim == 4 else None
        advice = f" It holds a {fits} ViT: set backbone.params.model: {fits}." if fits and fits != model else ""
        details = "; ".join(f"{label}: {', '.join(keys[:3])}{' ...' if len(keys) > 3 else ''}" for label, keys in
                            (("shape mismatch", wrong), ("missing", missing), ("unexpected", unexpected)) if keys)
        raise PluginError(f"weights file '{path}' does not fit model '{model}' ({details}).{advice}")
    vit.load_state_dict({k: v.float() for k, v in state.items()}, assign=True)


def new_vit(model: str, pretrained: bool = False) -> nn.Module:
    """A timm ViT without classifier that accepts any input size (position embeddings resampled)."""
    return _timm().create_model(model, pretrained=pretrained, num_classes=0, dynamic_img_size=True)


def vit_from_file(model: str, state: dict[str, torch.Tensor], path: Path) -> nn.Module:
    """A ViT holding `state` exactly; built on the meta device, as random init would be overwritten."""
    with torch.device("meta"):
        vit = new_vit(model)
    load_vit_state(vit, state, model, path)
    return vit


@contextmanager
def random_weights() -> Iterator[None]:
    """Random weights (`weights: none`) drawn from seed 0 whatever came before: the same random backbone in
    every run, so runs of a study compare, and share the feature cache, whichever cell a worker ran first."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        yield


def build_vit(model: str, weights: str, plugin: str) -> nn.Module:
    """A timm DINO ViT with the asked-for weights, in eval mode, without gradients."""
    if weights == "hub":
        try:
            vit = new_vit(model, pretrained=True)
        except (OSError, RuntimeError, ValueError) as exc:  # no network, no cache, broken download
            raise PluginError(
                f"{plugin}: the pretrained weights of '{model}' could not be fetched from the Hugging Face hub "
                f"({_timm().models.get_pretrained_cfg(model).hf_hub_id}): {str(exc).splitlines()[0]} "
                f"{download_hint(model)}"
            ) from None
    elif weights == "none":
        with random_weights():
            vit = new_vit(model)
    else:
        path = Path(weights).expanduser()
        if not path.is_file():
            raise PluginError(f"{plugin}: weights file '{path}' does not exist. {download_hint(model)}")
        vit = vit_from_file(model, vit_state_dict(load_weights(path), path), path)
    return vit.eval().requires_grad_(False)


class DinoFeatures(nn.Module):
    """ImageNet-normalised RGB -> last-block patch tokens, E x h x w."""

    def __init__(self, vit: nn.Module):
        super().__init__()
        self.vit = vit
        self.patch = vit.patch_embed.patch_size[0]
        cfg = vit.pretrained_cfg
        self.register_buffer("mean", torch.tensor(cfg["mean"]).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(cfg["std"]).view(1, 3, 1, 1))

    def forward(self, image: np.ndarray) -> torch.Tensor:
        """One H x W x 3 image, or a batch B x H x W x 3 (then B x E x h x w)."""
        batch = np.ascontiguousarray(image if image.ndim == 4 else image[None])
        H, W = batch.shape[1:3]
        x = torch.from_numpy(batch).to(self.mean.device)
        x = (x.permute(0, 3, 1, 2).float() / 255 - self.mean) / self.std
        # The grid must tile the image: sizes that are not multiples of the patch are resized to the nearest ones.
        h, w = max(1, round(H / self.patch)), max(1, round(W / self.patch))
        if (h * self.patch, w * self.patch) != (H, W):
            x = F.interpolate(x, size=(h * self.patch, w * self.patch), mode="bilinear", align_corners=False)
        tokens = self.vit.forward_features(x)[:, self.vit.num_prefix_tokens:]
        dense = tokens.transpose(1, 2).reshape(len(batch), -1, h, w).contiguous()
        return dense if image.ndim == 4 else dense[0]


class DinoBackbone(Backbone):
    """DINO ViT patch features (timm): E=384 (ViT-S) or 768 (ViT-B), stride = patch size."""

    name = "dino"

    class Params(Params):
        model: ViTModel = Field("vit_small_patch8_224.dino", description="timm DINO ViT; patch 8 or 16")
        weights: str = Field("hub", min_length=1, description=WEIGHTS_HELP)

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.net = DinoFeatures(build_vit(self.params.model, self.params.weights, self.name)).to(self.context.device)
        self.dim = self.net.vit.embed_dim

    @torch.no_grad()
    def extract(self, image: np.ndarray) -> Features:
        dense = self.net(image)
        return Features(dense=dense, stride=image.shape[0] / dense.shape[1])

    @torch.no_grad()
    def extract_batch(self, images: list[np.ndarray]) -> list[Features]:
        dense = self.net(np.stack(images))
        return [Features(dense=d.contiguous(), stride=images[0].shape[0] / d.shape[1]) for d in dense]


@hookimpl
def register_backbones(register):
    register(DinoBackbone)
