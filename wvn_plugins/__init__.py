"""wvn-plugins: online self-supervised visual traversability learning, as a plugin framework.

This module is the plugin contract: everything a plugin needs is importable from here
(the slot base classes and `Params`, `hookimpl`, the data types and events that flow
through the hooks, the errors to raise, and the helpers the built-ins use). The rest of
the package is in layers (docs/architecture.md). Names are resolved lazily so that
``wvn --help`` does not import torch.
"""

import os
from importlib import import_module
from typing import TYPE_CHECKING, Any

from . import _moved

# OpenMP threads that spin while waiting steal the cores that the other pipeline stages
# (a subsampler thread, the learning process) need (docs/features.md). Only effective when
# set before torch is first imported; a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"

_EXPORTS = {
    # writing a plugin
    "hookimpl": "plugin.hookspecs",
    "Params": "plugin.base",
    "Context": "plugin.base",
    "Plugin": "plugin.base",
    "Backbone": "plugin.interfaces",
    "Subsampler": "plugin.interfaces",
    "Score": "plugin.interfaces",
    "InferenceMode": "plugin.interfaces",
    "Observer": "plugin.interfaces",
    "Mapper": "plugin.navigation",
    "Planner": "plugin.navigation",
    "Follower": "plugin.navigation",
    "GridMap": "core.grid",
    "load_weights": "plugin.weights",
    # what flows through the slots and hooks
    "CameraInfo": "core.types",
    "Frame": "core.types",
    "RobotInfo": "core.types",
    "RobotState": "core.types",
    "ScoredState": "core.types",
    "Features": "core.types",
    "Segments": "core.types",
    "Prediction": "core.types",
    "FrameEvent": "core.types",
    "TrainingStepEvent": "core.types",
    "RunStartedEvent": "core.types",
    "MissionEvent": "core.types",
    "NavigationStepEvent": "core.types",
    "LOSS_KEYS": "core.types",
    "RunSummary": "core.types",
    "TraversabilityModel": "core.model",
    "Pose": "core.geometry",
    # feature-map helpers (bilinear upsampling and segment means, docs/features.md)
    "segment_means": "core.pooling",
    "upsample": "core.pooling",
    "bilinear_taps": "core.pooling",
    "interpolation_matrix": "core.pooling",
    # pictures: traversability in the overlays' colours (red below the threshold, blue above)
    "colorize": "report.plots",
    # errors
    "WvnError": "core.errors",
    "ConfigError": "core.errors",
    "PluginError": "core.errors",
    "RecordingError": "core.errors",
    "InputError": "core.errors",
    "CheckpointError": "core.errors",
    # using the framework
    "load_config": "config",
    "get_registry": "plugin.registry",
    "PluginRegistry": "plugin.registry",
}
__all__ = sorted(_EXPORTS)

_moved.install()

if TYPE_CHECKING:  # what type checkers see; at run time __getattr__ imports on first use
    from .config import load_config
    from .core.errors import CheckpointError, ConfigError, InputError, PluginError, RecordingError, WvnError
    from .core.geometry import Pose
    from .core.model import TraversabilityModel
    from .core.pooling import bilinear_taps, interpolation_matrix, segment_means, upsample
    from .core.types import (LOSS_KEYS, CameraInfo, Features, Frame, FrameEvent, MissionEvent, NavigationStepEvent,
                             Prediction, RobotInfo, RobotState, RunStartedEvent, RunSummary, ScoredState, Segments,
                             TrainingStepEvent)
    from .plugin.hookspecs import hookimpl
    from .core.grid import GridMap
    from .plugin.base import Context, Params, Plugin
    from .plugin.interfaces import Backbone, InferenceMode, Observer, Score, Subsampler
    from .plugin.navigation import Follower, Mapper, Planner
    from .plugin.registry import PluginRegistry, get_registry
    from .report.plots import colorize
    from .plugin.weights import load_weights


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    if name in _moved.MOVED:  # `import wvn_plugins.errors` then `wvn_plugins.errors.X`: an old path
        return import_module(f".{name}", __name__)
    raise AttributeError(f"module 'wvn_plugins' has no attribute {name!r}")
