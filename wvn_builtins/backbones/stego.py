"""STEGO: a DINO ViT plus STEGO's projection head (paper Sec. 3.2.1; Hamilton et al. 2022).

The head maps DINO's patch features (E x h x w) to codes (dim x h x w, 90 in the paper)
as a linear 1x1 conv plus a conv-ReLU-conv branch, summed. Weights come from one
PyTorch Lightning ``.ckpt`` that holds both the ViT and the head, in either layout:

- the original STEGO release (mhamilton723/STEGO): ``net.model.*`` (ViT),
  ``net.cluster1.0.*`` (linear), ``net.cluster2.{0,2}.*`` (nonlinear);
- the WVN authors' re-implementation (leggedrobotics/self_supervised_segmentation):
  ``backbone.model.*``, ``segmentation_head.linear.0.*``,
  ``segmentation_head.nonlinear.{0,2}.*``.

The code dimension is read from the checkpoint. Other entries (probes, decoder,
optimiser state, the pickled training config) are ignored; the config is read without
running code (`wvn_plugins.plugin.weights`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from wvn_plugins import Backbone, Features, Params, PluginError, hookimpl

from .dino import ViTModel

# ViT, linear branch, nonlinear branch: key prefixes per checkpoint layout.
LAYOUTS = {
    "STEGO release": ("net.model.", "net.cluster1.", "net.cluster2."),
    "WVN self_supervised_segmentation": (
        "backbone.model.", "segmentation_head.linear.", "segmentation_head.nonlinear."),
}
RELEASE_URL = "https://marhamilresearch4.blob.core.windows.net/stego-public/saved_models/cocostuff27_vit_base_5.ckpt"
WEIGHTS_HELP = ("'hub' (download the STEGO release once; ViT-B/8 only), a local STEGO .ckpt, "
                "or 'none' (random, for tests)")
RELEASES = {"vit_base_patch8_224.dino": RELEASE_URL}  # the only published STEGO head on a DINO ViT we know of


def download_hint() -> str:
    name = RELEASE_URL.rsplit("/", 1)[-1]
    return (
        f"Download the STEGO release checkpoint {name} (ViT-B/8) from {RELEASE_URL}, or the WVN authors' "
        "stego_cocostuff27_vit_base_5_cluster_linear_fine_tuning.ckpt (see leggedrobotics/"
        "self_supervised_segmentation, models/download_pretrained.sh), and point the config at it: "
        f"backbone.params.weights: /path/to/{name} with backbone.params.model: vit_base_patch8_224.dino"
    )


def split_checkpoint(raw: object, path: Path) -> tuple[dict, dict]:
    """(ViT state, head state) of a STEGO checkpoint in either known layout."""
    state = raw.get("state_dict", raw) if isinstance(raw, dict) else None
    if not isinstance(state, dict):
        raise PluginError(f"STEGO checkpoint '{path}' holds no state dict (found {type(raw).__name__})")
    for vit_prefix, linear, nonlinear in LAYOUTS.values():
        if any(k.startswith(vit_prefix) for k in state):
            vit = {k.removeprefix(vit_prefix): v for k, v in state.items() if k.startswith(vit_prefix)}
            head = {f"{branch}.{k.removeprefix(prefix)}": v
                    for branch, prefix in (("linear", linear), ("nonlinear", nonlinear))
                    for k, v in state.items() if k.startswith(prefix)}
            return vit, head
    expected = "; ".join(f"{name}: {', '.join(p + '*' for p in prefixes)}" for name, prefixes in LAYOUTS.items())
    found = ", ".join(sorted({k.split(".")[0] + ".*" for k in state})[:8])
    raise PluginError(f"'{path}' is not a STEGO checkpoint: its state dict has {found}; expected {expected}")


class StegoBackbone(Backbone):
    """DINO ViT + STEGO head: 90-d codes (E = the head's code dimension), codes also in extras['codes']."""

    name = "stego"

    class Params(Params):
        model: ViTModel = Field("vit_small_patch8_224.dino", description="timm DINO ViT under the head")
        weights: str = Field("hub", min_length=1, description=WEIGHTS_HELP)
        dim: int = Field(
            90, ge=1, description="code dimension of a random head (weights: none); a checkpoint sets its own")
        output: Literal["codes", "dino"] = Field(
            "codes", description="dense features: STEGO 'codes' or the 'dino' features under them (codes in extras)"
        )

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        from wvn_plugins import load_weights

        from .vit import (DinoFeatures, StegoHead, build_vit, load_head, random_weights,  # torch: once built
                          vit_from_file)

        model, weights = self.params.model, self.params.weights
        if weights == "none":
            vit = build_vit(model, "none", self.name)
            with random_weights():
                head = StegoHead(vit.embed_dim, self.params.dim)
        else:
            path = self._release(model) if weights == "hub" else Path(weights).expanduser()
            if not path.is_file():
                raise PluginError(f"{self.name}: weights file '{path}' does not exist. {download_hint()}")
            vit_state, head_state = split_checkpoint(load_weights(path), path)
            vit = vit_from_file(model, vit_state, path)
            head = load_head(head_state, vit.embed_dim, path)
        self.net = DinoFeatures(vit.eval().requires_grad_(False)).to(self.context.device)
        self.head = head.eval().requires_grad_(False).to(self.context.device)
        self.dim = self.head.linear[0].out_channels if self.params.output == "codes" else vit.embed_dim

    def _release(self, model: str) -> Path:
        """The published STEGO checkpoint for `model`, downloaded once into torch's hub cache."""
        url = RELEASES.get(model)
        if url is None:
            raise PluginError(
                f"{self.name}: no published STEGO checkpoint is known for model '{model}' (weights: hub). "
                + download_hint()
            )
        import torch

        path = Path(torch.hub.get_dir()) / "checkpoints" / url.rsplit("/", 1)[-1]
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                torch.hub.download_url_to_file(url, str(path))
            except OSError as exc:  # no network; urllib's URLError is an OSError
                raise PluginError(f"{self.name}: could not download {url} ({exc}). {download_hint()}") from None
        return path

    def extract(self, image: np.ndarray) -> Features:
        import torch

        dino = self.net(image)
        with torch.no_grad():
            codes = self.head(dino[None])[0]
        dense = codes if self.params.output == "codes" else dino
        return Features(dense=dense, stride=image.shape[0] / dino.shape[1], extras={"codes": codes})

    def extract_batch(self, images: list[np.ndarray]) -> list[Features]:
        import torch

        dino = self.net(np.stack(images))
        with torch.no_grad():
            codes = self.head(dino)
        dense = codes if self.params.output == "codes" else dino
        return [Features(dense=d.contiguous(), stride=images[0].shape[0] / dino.shape[2], extras={"codes": c.contiguous()})
                for d, c in zip(dense, codes)]


@hookimpl
def register_backbones(register):
    register(StegoBackbone)
