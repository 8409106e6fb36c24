"""The observers of one run: the `Observer` classes enabled in its config, built with their params, and the
module observers (plugin modules with observer hooks) it did not turn off.

A run calls `notify(hook, **event)`; whatever an observer raises comes back as one line naming it (the
runtime counts them as ``observer_error``), and the run goes on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .boundary import plugin_label
from .interfaces import OBSERVER_HOOKS, Observer

if TYPE_CHECKING:
    from .registry import PluginRegistry


class Observers:
    def __init__(self, registry: PluginRegistry, built: list[Observer], off: frozenset[str] = frozenset()):
        self.registry = registry
        self.built = built
        self.off = off  # pluggy names of the module observers the config turned off

    @property
    def active(self) -> bool:
        """Anything listens (then the runtimes assemble what only observers need, e.g. the mission's nodes)."""
        return bool(self.built) or any(
            impl.plugin_name not in self.off
            for hook in OBSERVER_HOOKS for impl in getattr(self.registry.manager.hook, hook).get_hookimpls())

    def notify(self, hook: str, **kwargs) -> list[str]:
        """Call `hook` on every observer; returns one "observer 'NAME' (...): Error: message" per failure."""
        assert hook in OBSERVER_HOOKS, hook
        problems = []
        for observer in self.built:
            try:
                getattr(observer, hook)(**kwargs)
            except Exception as exc:  # an observer never takes the run down
                problems.append(f"{plugin_label('observer', observer)}: {type(exc).__name__}: {exc}")
        return problems + self.registry.notify(hook, skip=self.off, **kwargs)

    def outputs(self) -> list[str]:
        """What the observers wrote (files) or streamed to (addresses), for the run's closing summary."""
        places = []
        for observer in self.built:
            try:
                places += [str(place) for place in observer.outputs()]
            except Exception:  # an observer's bug costs its summary line, not the run
                continue
        return places
