"""wvn-plugins: online self-supervised visual traversability learning, as a plugin framework.

What a plugin author needs is importable from here: `hookimpl`, the slot base classes
and `Params`. Names are resolved lazily so that ``wvn --help`` does not import torch.
"""

import os
from importlib import import_module

# OpenMP threads that spin while waiting steal the cores that the other pipeline stages
# (a subsampler thread, the learning process) need: measured 15x slower ViT frames on
# a loaded 2-core machine. Passive waiting costs nothing measurable when idle. Only
# effective when set before torch is first imported; a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"

_EXPORTS = {
    "hookimpl": "plugin.hookspecs",
    "Params": "plugin.interfaces",
    "Context": "plugin.interfaces",
    "Plugin": "plugin.interfaces",
    "Backbone": "plugin.interfaces",
    "Subsampler": "plugin.interfaces",
    "Score": "plugin.interfaces",
    "InferenceMode": "plugin.interfaces",
    "CameraInfo": "core.types",
    "Frame": "core.types",
    "RobotState": "core.types",
    "ScoredState": "core.types",
    "Features": "core.types",
    "Segments": "core.types",
    "Prediction": "core.types",
    "Pose": "core.geometry",
    "WvnError": "core.errors",
    "load_config": "config",
    "get_registry": "plugin.registry",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module 'wvn_plugins' has no attribute {name!r}")
