"""The torch side of the `dino` and `stego` backbones: timm ViTs, their weights, STEGO's head.

Apart from the plugin classes (dino.py, stego.py) so that listing plugins and checking a
config (`wvn plugins`, `wvn config show`) imports neither torch nor timm; a backbone
imports this module when it is built.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from wvn_plugins import PluginError, load_weights

VIT_BY_SHAPE = {(384, 8): "vit_small_patch8_224.dino", (384, 16): "vit_small_patch16_224.dino",
                (768, 8): "vit_base_patch8_224.dino", (768, 16): "vit_base_patch16_224.dino"}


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

    @torch.no_grad()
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


class StegoHead(nn.Module):
    """STEGO's segmentation head: linear 1x1 conv + (1x1 conv, ReLU, 1x1 conv), summed."""

    def __init__(self, in_dim: int, dim: int):
        super().__init__()
        self.linear = nn.Sequential(nn.Conv2d(in_dim, dim, 1))
        self.nonlinear = nn.Sequential(nn.Conv2d(in_dim, in_dim, 1), nn.ReLU(), nn.Conv2d(in_dim, dim, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(x) + self.nonlinear(x)


def load_head(state: dict, in_dim: int, path: Path) -> StegoHead:
    """The head in `state`, its code dimension read from the linear branch."""
    linear = state.get("linear.0.weight")
    head = StegoHead(in_dim, linear.shape[0] if linear is not None and linear.ndim == 4 else 1)
    own = head.state_dict()
    if set(state) != set(own) or any(own[k].shape != v.shape for k, v in state.items()):
        found = ", ".join(f"{k} {list(v.shape)}" for k, v in state.items()) or "no head weights"
        raise PluginError(
            f"STEGO checkpoint '{path}': its head ({found}) does not fit a {in_dim}-d ViT with a "
            "linear (1x1 conv) and a nonlinear (1x1 conv, ReLU, 1x1 conv) branch"
        )
    head.load_state_dict(state)
    return head
