"""The module paths of wvn_plugins before its layers (0.1.0), kept working.

Each old module is an alias of the modules its names moved to: ``from wvn_plugins.errors
import PluginError`` still gives `wvn_plugins.core.errors.PluginError` (the same class),
with a DeprecationWarning naming the new path. New code imports a plugin author's names
from `wvn_plugins` itself and everything else from its layer (docs/architecture.md).
"""

from __future__ import annotations

import sys
import warnings
from importlib import import_module
from types import ModuleType

PACKAGE = "wvn_plugins"
# old module -> the modules its names are in now, searched in order
MOVED: dict[str, tuple[str, ...]] = {
    "errors": ("core.errors",),
    "types": ("core.types",),
    "geometry": ("core.geometry",),
    "model": ("core.model",),
    "checkpoint": ("core.checkpoint",),
    "pooling": ("core.pooling",),
    "interfaces": ("plugin.interfaces",),
    "hookspecs": ("plugin.hookspecs",),
    "plugins": ("plugin.registry",),
    "weights": ("plugin.weights",),
    "features": ("pipeline.features", "core.images", "core.threads", "plugin.boundary"),
    "learner": ("learning.learner", "learning.model_file"),
    "mission": ("learning.mission",),
    "supervision": ("learning.supervision",),
    "recording": ("data.recording", "core.types"),
    "sources": ("data.sources",),
    "convert": ("data.convert",),
    "sim": ("data.sim",),
    "evaluate": ("report.evaluate",),
    "scheduler": ("runtime.scheduler",),
    "replay": ("runtime.replay", "runtime.run", "core.files", "report.summary"),
    "live": ("runtime.live", "runtime.live.feature", "runtime.run", "core.files", "report.summary"),
    "study": ("runtime.study",),
    "predict": ("runtime.predict", "learning.model_file"),
    "demo": ("runtime.demo",),
}


class MovedModule(ModuleType):
    """Stands at an old module path; an attribute comes from the first new module that has it."""

    def __init__(self, name: str, targets: tuple[str, ...]):
        super().__init__(name, f"Moved to {', '.join(targets)} (docs/architecture.md).")
        self._targets = targets

    def __getattr__(self, attr: str):
        if attr.startswith("__"):
            raise AttributeError(attr)
        for target in self._targets:
            value = getattr(import_module(target), attr, _MISSING)
            if value is not _MISSING:
                warnings.warn(f"{self.__name__} moved: import {attr} from {target} (names a plugin uses: from "
                              f"{PACKAGE})", DeprecationWarning, stacklevel=2)
                return value
        raise AttributeError(f"module {self.__name__!r} has no attribute {attr!r}")

    def __dir__(self) -> list[str]:
        return sorted({name for target in self._targets for name in dir(import_module(target))})


_MISSING = object()


def install() -> None:
    """Put an alias at every old path (nothing is imported until a name is asked for)."""
    for old, targets in MOVED.items():
        sys.modules.setdefault(f"{PACKAGE}.{old}", MovedModule(f"{PACKAGE}.{old}",
                                                               tuple(f"{PACKAGE}.{t}" for t in targets)))
