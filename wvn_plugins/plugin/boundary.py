"""The plugin boundary: how messages name a plugin, and the checks of what it returns.

A plugin's own exception (anything but a `WvnError`) becomes a `PluginError` naming the
plugin and its distribution; what a backbone, subsampler or inference mode returns is
checked against its slot's contract (`interfaces.py`) before anything else uses it.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
import torch

from ..core.errors import PluginError, WvnError
from ..core.types import Features, Prediction
from .interfaces import Backbone


def plugin_label(slot: str, plugin: object) -> str:
    """How messages name a plugin: "backbone 'dino' (distribution 'wvn-plugins' 0.1.0)".

    The distribution is known when the plugin was built from the registry: its `Context`
    carries it (`PluginInfo.build`); otherwise only the slot and name.
    """
    context = getattr(plugin, "context", None)
    origin = getattr(context, "origin", "")
    return f"{slot} '{getattr(plugin, 'name', type(plugin).__name__)}'" + (f" ({origin})" if origin else "")


def guarded(label: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    """`fn`, with an exception that is not a `WvnError` turned into a `PluginError` naming the plugin."""
    def call(*args: Any) -> Any:
        try:
            return fn(*args)
        except WvnError:
            raise
        except Exception as exc:  # the plugin's own bug on this input
            raise PluginError(f"{label} raised {type(exc).__name__}: {exc}") from exc
    return call


def check_features(plugin: str, backbone: Backbone, features: object) -> None:
    """What a backbone returned: `Features` of its declared dim E, finite, with a positive stride."""
    expected = f"Features with dense float32 {backbone.dim} x h x w (its declared dim E={backbone.dim})"
    if not isinstance(features, Features):
        raise PluginError(f"{plugin} returned a {type(features).__name__}; expected {expected}")
    dense = features.dense
    if not isinstance(dense, torch.Tensor) or dense.dtype != torch.float32 or dense.ndim != 3 \
            or dense.shape[0] != backbone.dim or 0 in dense.shape:
        seen = f"{dense.dtype} tensor of shape {list(dense.shape)}" if isinstance(dense, torch.Tensor) \
            else type(dense).__name__
        raise PluginError(f"{plugin} returned dense features as a {seen}; expected {expected}")
    if not bool(torch.isfinite(dense).all()):
        raise PluginError(f"{plugin} returned non-finite (NaN or inf) features; expected finite values")
    if not (isinstance(features.stride, (int, float)) and math.isfinite(features.stride) and features.stride > 0):
        raise PluginError(f"{plugin} returned stride {features.stride!r}; expected a positive number of pixels")
    for key, extra in features.extras.items():
        if not isinstance(extra, torch.Tensor) or extra.ndim != 3 or extra.shape[1:] != dense.shape[1:]:
            seen = str(list(extra.shape)) if isinstance(extra, torch.Tensor) else type(extra).__name__
            raise PluginError(f"{plugin} returned extras['{key}'] of shape {seen}; "
                              f"expected a C x {dense.shape[1]} x {dense.shape[2]} tensor like the features")


def check_segments(plugin: str, labels: object, size: tuple[int, int]) -> None:
    """What a subsampler returned: an int64 H x W map of ids 0..N-1, each used, -1 for no segment."""
    H, W = size
    expected = f"an int64 tensor of shape [{H}, {W}] with ids 0..N-1 (each used) and -1 for no segment"
    if not isinstance(labels, torch.Tensor) or labels.dtype != torch.int64 or tuple(labels.shape) != (H, W):
        seen = f"{labels.dtype} tensor of shape {list(labels.shape)}" if isinstance(labels, torch.Tensor) \
            else type(labels).__name__
        raise PluginError(f"{plugin} returned a {seen}; expected {expected}")
    ids = labels[labels >= 0]
    if ids.numel() == 0 or int(labels.min()) < -1:
        raise PluginError(
            f"{plugin} returned ids from {int(labels.min())} to {int(labels.max())}; expected {expected}")
    used = torch.bincount(ids)
    if bool((used == 0).any()):
        gaps = torch.nonzero(used == 0).flatten()[:5].tolist()
        raise PluginError(
            f"{plugin} returned ids up to {len(used) - 1} but no pixel has ids {gaps}; expected {expected}")


def check_prediction(name: str, prediction: object, size: tuple[int, int]) -> None:
    """What an inference mode returned: traversability and confidence, float32, of the image's size, in [0, 1].

    `name`: the plugin as messages name it, e.g. "inference 'segment' (distribution ...)".
    """
    expected = f"a Prediction with float32 traversability and confidence arrays of shape {list(size)} in [0, 1]"
    if not isinstance(prediction, Prediction):
        raise PluginError(f"{name} returned a {type(prediction).__name__}; expected {expected}")
    for field in ("traversability", "confidence"):
        array = getattr(prediction, field)
        shape = list(getattr(array, "shape", ()))
        if shape != list(size) or getattr(array, "dtype", None) != "float32":
            raise PluginError(f"{name} returned {field} of shape {shape} and dtype "
                              f"{getattr(array, 'dtype', type(array).__name__)}; expected {expected}")
        if not bool(((array >= 0) & (array <= 1)).all()):  # NaN fails both comparisons
            raise PluginError(f"{name} returned {field} with values from {np.nanmin(array)} to {np.nanmax(array)}"
                              f"{' and NaN' if np.isnan(array).any() else ''}; expected {expected}")
