"""The plugin boundary: how messages name a plugin, and the checks of what it returns.

A plugin's own exception (anything but a `WvnError`) becomes a `PluginError` naming the
plugin and its distribution; what a plugin returns, and what it leaves in an attribute
the core reads (`Backbone.dim`, `Subsampler.needs_features`, `Score.skipped`, what
`state_dict()` returns), is checked against its slot's contract (`interfaces.py`) before
anything else uses it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, Callable

import numpy as np
import torch

from ..core.errors import PluginError, WvnError
from ..core.geometry import Pose
from ..core.grid import GridMap
from ..core.types import Features, Prediction, ScoredState
from .interfaces import Backbone, Plugin, Score, Subsampler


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
    low = int(labels.min())
    # a map without -1 (SLIC's, every frame) is counted as it is: the masked copy cost 0.4 ms at 224 x 224
    ids = labels.flatten() if low >= 0 else labels[labels >= 0]
    if ids.numel() == 0 or low < -1:
        raise PluginError(f"{plugin} returned ids from {low} to {int(labels.max())}; expected {expected}")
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


def check_attributes(label: str, plugin: Plugin) -> None:
    """What the core reads from a plugin it has just built: a backbone's `dim`, a subsampler's
    `needs_features`, a score's `skipped`."""
    if isinstance(plugin, Backbone):
        dim = getattr(plugin, "dim", None)
        if not (isinstance(dim, int) and not isinstance(dim, bool) and dim > 0):
            raise PluginError(f"{label} has dim = {dim!r}; expected its feature size E, an int > 0 "
                              "(set by the class or by __init__)")
    if isinstance(plugin, Subsampler) and not isinstance(plugin.needs_features, bool):
        raise PluginError(f"{label} has needs_features = {plugin.needs_features!r}; expected True or False")
    if isinstance(plugin, Score):
        check_skipped(label, plugin)


def check_skipped(label: str, score: Score) -> dict[str, int]:
    """A score's `skipped`: the states it could not use, by cause (the core reports them as 'score_<cause>')."""
    skipped = getattr(score, "skipped", {})
    if not (isinstance(skipped, Mapping) and all(isinstance(cause, str) and isinstance(n, int)
                                                 and not isinstance(n, bool) and n >= 0
                                                 for cause, n in skipped.items())):
        raise PluginError(f"{label} has skipped = {skipped!r} ({type(skipped).__name__}); expected a dict of "
                          "cause -> count of states it could not use, e.g. {'non_finite': 2} (Score.skipped)")
    return dict(skipped)


def check_scored(label: str, scored: object) -> list[ScoredState]:
    """What a score's `update` or `flush` returned: a list of `ScoredState` with a finite t, a Pose and tau in
    [0, 1]."""
    expected = "a list of ScoredState(t, T_world_base, tau) with a finite t, a Pose and tau in [0, 1]"
    if not isinstance(scored, (list, tuple)):
        raise PluginError(f"{label} returned a {type(scored).__name__}; expected {expected}")
    for item in scored:
        if not isinstance(item, ScoredState):
            raise PluginError(f"{label} returned a list holding a {type(item).__name__}; expected {expected}")
        tau, t = item.tau, item.t
        if not (isinstance(t, (int, float)) and math.isfinite(t)):
            raise PluginError(f"{label} returned a score at t = {t!r}; expected {expected}")
        if not (isinstance(tau, (int, float)) and 0.0 <= tau <= 1.0):  # NaN fails both comparisons
            raise PluginError(f"{label} returned tau = {tau!r} at t = {t} s; expected {expected}")
        if not isinstance(item.T_world_base, Pose):
            raise PluginError(f"{label} returned a pose of type {type(item.T_world_base).__name__} at t = {t} s; "
                              f"expected {expected}")
    return list(scored)


PLAIN = (str, int, float, bool, type(None), torch.Tensor)
PLAIN_WORDS = "plain data (dict, list, str, int, float, bool, None) and tensors"


def check_state(label: str, state: object) -> dict:
    """What a plugin's `state_dict()` returned: a dict of plain data and tensors, which a checkpoint loads
    without running code (torch.load(weights_only=True))."""
    if not isinstance(state, dict):
        raise PluginError(f"{label}: state_dict() returned a {type(state).__name__}; expected a dict of {PLAIN_WORDS}")
    _check_plain(label, state, "")
    return state


def _check_plain(label: str, value: object, where: str) -> None:
    if isinstance(value, (dict, list, tuple)):
        items = value.items() if isinstance(value, dict) else enumerate(value)
        for key, item in items:
            if not isinstance(key, (str, int)):
                raise PluginError(f"{label}: state_dict() has the key {key!r} in '{where}'; expected str or int keys")
            _check_plain(label, item, f"{where}.{key}" if where else str(key))
    elif not isinstance(value, PLAIN):
        raise PluginError(f"{label}: state_dict() holds a {type(value).__name__} at '{where}'; expected "
                          f"{PLAIN_WORDS}, so that a checkpoint loads without running code (a numpy array: "
                          "torch.from_numpy)")


def check_grid(label: str, grid: object) -> GridMap:
    """What a mapper's `map` returned: a GridMap with a positive resolution, a finite origin and matching arrays
    of traversability (NaN unknown, else in [0, 1]) and confidence in [0, 1]."""
    expected = "a GridMap with a finite origin, resolution > 0 and equal-shaped float arrays in [0, 1] (NaN: unknown)"
    if not isinstance(grid, GridMap):
        raise PluginError(f"{label} returned a {type(grid).__name__}; expected {expected}")
    trav, conf = np.asarray(grid.traversability), np.asarray(grid.confidence)
    if not (isinstance(grid.resolution, (int, float)) and grid.resolution > 0 and trav.ndim == 2
            and trav.shape == conf.shape and np.shape(grid.origin) == (2,) and np.isfinite(grid.origin).all()):
        raise PluginError(f"{label} returned a map of resolution {grid.resolution!r}, origin {grid.origin!r}, "
                          f"arrays {list(trav.shape)} and {list(conf.shape)}; expected {expected}")
    known = trav[~np.isnan(trav)]
    if not (((known >= 0) & (known <= 1)).all() and ((conf >= 0) & (conf <= 1)).all()):
        raise PluginError(f"{label} returned values outside [0, 1]; expected {expected}")
    return grid


def check_path(label: str, path: object) -> np.ndarray | None:
    """What a planner returned: None (no path) or N >= 1 finite world points, N x 2."""
    if path is None:
        return None
    array = np.asarray(path, dtype=float) if isinstance(path, (np.ndarray, list, tuple)) else None
    if array is None or array.ndim != 2 or array.shape[1] != 2 or len(array) == 0 or not np.isfinite(array).all():
        seen = f"an array of shape {list(array.shape)}" if array is not None else f"a {type(path).__name__}"
        raise PluginError(f"{label} returned {seen}{' with non-finite values' if array is not None and array.size else ''}; "
                          "expected None (no path) or an N x 2 array of finite world x, y (N >= 1)")
    return array


def check_command(label: str, command: object) -> tuple[float, float]:
    """What a follower returned: (forward speed m/s, turn rate rad/s), both finite."""
    ok = isinstance(command, (tuple, list)) and len(command) == 2 and all(
        isinstance(v, (int, float, np.floating)) and math.isfinite(v) for v in command)
    if not ok:
        raise PluginError(f"{label} returned {command!r}; expected (forward speed m/s, turn rate rad/s), both finite")
    return float(command[0]), float(command[1])  # type: ignore[index]
