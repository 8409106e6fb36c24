"""The feature cache's keys: what a backbone (and a subsampler that looks at the image alone) gives for a
frame depends on the plugin (its class, name, distribution and params), its weights (the bytes of every
tensor and array it holds and of every file a param names) and the resized image it sees (its size and
bytes); a key is the SHA-256 of those. The store is `wvn_plugins.core.cache` (docs/features.md, "Feature
cache").
"""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import torch

from ..core.cache import DEFAULT_LIMIT, FeatureCache, parse_size

__all__ = ["DEFAULT_LIMIT", "FeatureCache", "fingerprint", "image_key", "parse_size"]


def fingerprint(plugin) -> str:
    """SHA-256 of what a plugin's output depends on besides its input: class, name, origin, params, weights."""
    h = hashlib.sha256()
    cls = type(plugin)
    params = plugin.params.model_dump(mode="json")
    h.update(json.dumps([f"{cls.__module__}.{cls.__qualname__}", getattr(cls, "name", ""), plugin.context.origin,
                         params], sort_keys=True).encode())
    for name, value in sorted(vars(plugin).items()):  # the weights it holds, whatever their origin
        tensors: list = []
        if isinstance(value, torch.nn.Module):
            tensors = sorted(value.state_dict().items())
        elif isinstance(value, (torch.Tensor, np.ndarray)):
            tensors = [("", value)]
        for key, tensor in tensors:
            h.update(f"{name}.{key}".encode())
            _update(h, tensor)
    for key, value in sorted(params.items()):  # the files its params name (a weights file)
        if isinstance(value, str) and value and os.path.isfile(os.path.expanduser(value)):
            h.update(f"file:{key}".encode())
            with open(os.path.expanduser(value), "rb") as f:
                h.update(hashlib.file_digest(f, "sha256").digest())
    return h.hexdigest()


def image_key(prefix: str, image: np.ndarray) -> str:
    """The key of a plugin (its `fingerprint`) on one image: its shape and bytes."""
    h = hashlib.sha256(prefix.encode())
    h.update(repr((image.shape, str(image.dtype))).encode())
    h.update(np.ascontiguousarray(image).data)
    return h.hexdigest()


def _update(h, tensor) -> None:
    if not isinstance(tensor, np.ndarray):  # a torch tensor
        tensor = tensor.detach().cpu().contiguous()
        h.update(repr((tuple(tensor.shape), str(tensor.dtype))).encode())
        h.update(tensor.reshape(-1).view(torch.uint8).numpy().data if tensor.numel() else b"")
    else:
        array = np.ascontiguousarray(tensor)
        h.update(repr((array.shape, str(array.dtype))).encode())
        h.update(array.data)


