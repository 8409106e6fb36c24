"""Plugin discovery: entry points in the group ``wvn_plugins``, loaded with pluggy.

Built-in plugins register through the same entry points as third-party ones; this
module imports none of them by name. Environment variables:

- ``WVN_DISABLE_PLUGIN_AUTOLOAD=1``: load only this project's own distribution
  (``wvn-plugins``, the built-ins); no third-party entry point is imported.
- ``WVN_LOAD_PLUGINS=dist-a,dist-b``: load only these third-party distributions
  (the built-ins always load). An empty value loads none. A name that no installed
  plugin distribution has is reported (`unmatched`, a warning on stderr), with the
  nearest installed name.

A plugin that fails to import or to register is recorded with its distribution and
the cause (`PluginRegistry.failures`) and the others load on. Two classes claiming
one name in one slot are recorded as a clash (`PluginRegistry.clashes`): the name is
unusable, and only what asks for it fails, with a `PluginError` naming both
distributions; every other plugin and command works.
"""

from __future__ import annotations

import difflib
import multiprocessing
import os
import re
import sys
import traceback
from dataclasses import dataclass
from importlib.metadata import entry_points
from typing import Any

import pluggy
from pydantic import BaseModel

from . import hookspecs
from ..core.errors import PluginError
from .interfaces import OBSERVER_HOOKS, SLOTS, Observer, Plugin

ENTRY_POINT_GROUP = "wvn_plugins"
OWN_DISTRIBUTION = "wvn-plugins"
REGISTER_HOOKS = {
    "backbone": "register_backbones",
    "subsampler": "register_subsamplers",
    "score": "register_scores",
    "inference": "register_inference_modes",
    "observer": "register_observers",
    "mapper": "register_mappers",
    "planner": "register_planners",
    "follower": "register_followers",
}
KINDS: dict[str, type[Plugin]] = {**SLOTS, "observer": Observer}  # what a plugin may register: the slots, observers
_NAME = re.compile(r"^[a-z][a-z0-9_\-]*$")


def canonical(distribution: str) -> str:
    """PEP 503 name normalisation: 'My_Plugin' and 'my-plugin' are one distribution."""
    return re.sub(r"[-_.]+", "-", distribution).lower()


@dataclass(frozen=True)
class PluginInfo:
    slot: str
    name: str
    cls: type[Plugin]
    distribution: str
    version: str

    @property
    def origin(self) -> str:
        """Where the plugin comes from, as messages name it: "distribution 'wvn-plugins' 0.1.0"."""
        return f"distribution '{self.distribution}' {self.version}".rstrip()

    def build(self, params: dict[str, Any] | None = None, context=None) -> Plugin:
        """Validate `params` against the plugin's declared ones and construct it."""
        return self.cls(self.cls.Params(**(params or {})), context)


@dataclass(frozen=True)
class ModuleObserver:
    """A plugin module that implements observer hooks itself (no `Observer` class): on in every run unless
    the config's ``observers: {NAME: {enabled: false}}`` turns it off."""

    name: str  # its entry point's name
    plugin_name: str  # pluggy's name of it
    distribution: str
    version: str
    hooks: tuple[str, ...]

    @property
    def origin(self) -> str:
        return f"distribution '{self.distribution}' {self.version}".rstrip()


@dataclass(frozen=True)
class LoadFailure:
    distribution: str
    version: str
    entry_point: str
    cause: str  # "ExceptionType: message"
    details: str  # the traceback, for --debug


class PluginRegistry:
    """All plugins known to this process, per slot, plus the pluggy manager for observers."""

    def __init__(self) -> None:
        self.manager = pluggy.PluginManager(hookspecs.PROJECT)
        self.manager.add_hookspecs(hookspecs)
        self.plugins: dict[str, dict[str, PluginInfo]] = {kind: {} for kind in KINDS}  # the slots, then "observer"
        self.module_observers: dict[str, ModuleObserver] = {}  # entry-point name -> a module of observer hooks
        self.failures: list[LoadFailure] = []
        self.skipped: list[str] = []  # distributions not loaded because of the env vars
        self.unmatched: list[str] = []  # names in WVN_LOAD_PLUGINS that no installed plugin distribution has
        self.installed: list[str] = []  # third-party distributions with entry points in the group, loaded or not
        self.clashes: dict[tuple[str, str], list[PluginInfo]] = {}  # (slot, name) -> every plugin claiming it

    @property
    def hook(self):
        """Observer hooks: ``registry.hook.on_training_step(event=...)``."""
        return self.manager.hook

    def add(self, plugin: object, distribution: str, version: str = "", name: str | None = None) -> None:
        """Register a plugin module or object and collect the classes it registers.

        A failure inside its registration hooks is recorded, not raised; so is a name clash (`clashes`).
        """
        name = name or f"{distribution}:{getattr(plugin, '__name__', id(plugin))}"
        try:
            self.manager.register(plugin, name=name)
            found: list[tuple[str, object]] = []
            for slot, hook_name in REGISTER_HOOKS.items():
                for impl in getattr(self.manager.hook, hook_name).get_hookimpls():
                    if impl.plugin is plugin:
                        impl.function(register=lambda cls, slot=slot: found.append((slot, cls)))
            classes = [(slot, _check_class(slot, cls)) for slot, cls in found]
        except Exception as exc:  # a broken plugin must not take the others down
            if self.manager.is_registered(plugin):
                self.manager.unregister(plugin)
            self.failures.append(_failure(distribution, version, name, exc))
            return
        for slot, cls in classes:
            self._claim(PluginInfo(slot, cls.name, cls, distribution, version))
        hooks = tuple(h for h in OBSERVER_HOOKS
                      if any(impl.plugin is plugin for impl in getattr(self.manager.hook, h).get_hookimpls()))
        if hooks:
            short = name.rpartition(":")[2]
            self.module_observers[short] = ModuleObserver(short, name, distribution, version, hooks)

    def _claim(self, info: PluginInfo) -> None:
        key = (info.slot, info.name)
        if key in self.clashes:
            self.clashes[key].append(info)
        elif info.name in self.plugins[info.slot]:
            self.clashes[key] = [self.plugins[info.slot].pop(info.name), info]
        else:
            self.plugins[info.slot][info.name] = info

    def clash_message(self, slot: str, name: str) -> str:
        claims = " and ".join(f"distribution '{i.distribution}' {i.version}".rstrip()
                              for i in sorted(self.clashes[(slot, name)], key=lambda i: i.distribution))
        return (f"{slot} '{name}' is claimed by {len(self.clashes[(slot, name)])} plugins: {claims}. Uninstall all "
                "but one of them, or load only one with WVN_LOAD_PLUGINS=<distribution,...>.")

    def load_entry_points(self) -> None:
        disabled = os.environ.get("WVN_DISABLE_PLUGIN_AUTOLOAD", "").strip() not in ("", "0")
        allowed = os.environ.get("WVN_LOAD_PLUGINS")
        allowed_set = None if allowed is None else {canonical(d) for d in allowed.split(",") if d.strip()}
        found = sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: (e.dist.name if e.dist else "", e.name))
        self.installed = sorted({ep.dist.name for ep in found if ep.dist is not None
                                 and canonical(ep.dist.name) != OWN_DISTRIBUTION})
        if allowed is not None:
            known = {canonical(d) for d in self.installed} | {OWN_DISTRIBUTION}
            self.unmatched = [d.strip() for d in allowed.split(",") if d.strip() and canonical(d) not in known]
        for ep in found:
            dist = ep.dist.name if ep.dist is not None else "(unknown distribution)"
            version = ep.dist.version if ep.dist is not None else ""
            own = canonical(dist) == OWN_DISTRIBUTION
            if not own and (disabled or (allowed_set is not None and canonical(dist) not in allowed_set)):
                if dist not in self.skipped:
                    self.skipped.append(dist)
                continue
            try:
                module = ep.load()
            except Exception as exc:
                self.failures.append(_failure(dist, version, ep.name, exc))
                continue
            self.add(module, dist, version, name=f"{dist}:{ep.name}")

    def get(self, slot: str, name: str) -> PluginInfo:
        if (slot, name) in self.clashes:
            raise PluginError(self.clash_message(slot, name))
        try:
            return self.plugins[slot][name]
        except KeyError:
            raise PluginError(self.unknown_message(slot, name)) from None

    def unknown_message(self, slot: str, name: object) -> str:
        available = ", ".join(sorted(self.plugins[slot])) or "(none)"
        msg = (
            f"{slot} '{name}' is not available (plugin may not be installed); "
            f"available {slot} plugins: {available}."
        )
        if self.failures:
            broken = ", ".join(f"'{f.distribution}' ({f.cause})" for f in self.failures)
            msg += f" These plugin distributions failed to load: {broken}."
        if self.skipped:
            msg += f" Not loaded because of WVN_DISABLE_PLUGIN_AUTOLOAD/WVN_LOAD_PLUGINS: {', '.join(self.skipped)}."
        if self.unmatched:
            msg += f" {self.unmatched_message()}"
        return msg

    def unmatched_message(self) -> str:
        """What WVN_LOAD_PLUGINS names that is not installed, the plugin distributions that are, and the
        nearest of those to each name (a typo: 'wvn-gird' -> 'wvn-grid')."""
        installed = self.installed
        by_canonical = {canonical(d): d for d in installed}
        names = []
        for name in self.unmatched:
            near = difflib.get_close_matches(canonical(name), list(by_canonical), n=1, cutoff=0.6)
            names.append(f"'{name}'" + (f" (did you mean '{by_canonical[near[0]]}'?)" if near else ""))
        return (f"WVN_LOAD_PLUGINS names {', '.join(names)}, which no installed plugin distribution is; "
                f"installed plugin distributions: {', '.join(installed) or '(none besides wvn-plugins)'} "
                "(the names `pip list` shows; the built-ins of wvn-plugins always load).")

    def notify(self, hook_name: str, skip: frozenset[str] = frozenset(), **kwargs) -> list[str]:
        """Call an observer hook of every module observer but those named in `skip` (pluggy names); an
        observer that raises is reported, not fatal.

        Returns one "plugin: error" line per failing observer (the runtime counts them).
        """
        problems = []
        for impl in getattr(self.manager.hook, hook_name).get_hookimpls():
            if impl.plugin_name in skip:
                continue
            try:
                impl.function(**kwargs)
            except Exception as exc:
                problems.append(f"{impl.plugin_name}: {type(exc).__name__}: {exc}")
        return problems


def _check_class(slot: str, cls: object) -> type[Plugin]:
    """`cls` itself, once it is known to be a plugin class of that slot."""
    base = KINDS[slot]
    if not (isinstance(cls, type) and issubclass(cls, base)):
        raise TypeError(f"registered {cls!r} as a {slot}, but it is not a subclass of {base.__module__}.{base.__name__}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not _NAME.match(name):
        raise TypeError(f"{cls.__name__}.name = {name!r}; expected a lower-case identifier like 'my_plugin'")
    if not (isinstance(cls.Params, type) and issubclass(cls.Params, BaseModel)):
        raise TypeError(f"{cls.__name__}.Params must derive from wvn_plugins.Params")
    return cls


def _failure(dist: str, version: str, entry_point: str, exc: BaseException) -> LoadFailure:
    return LoadFailure(
        dist, version, entry_point, f"{type(exc).__name__}: {exc}",
        "".join(traceback.format_exception(exc)),
    )


_default: PluginRegistry | None = None


def get_registry() -> PluginRegistry:
    """The process-wide registry, loaded from entry points on first use."""
    global _default
    if _default is None:
        registry = PluginRegistry()
        registry.load_entry_points()
        _default = registry
        if registry.unmatched and multiprocessing.parent_process() is None:  # once, not in every worker
            print(f"wvn: warning: {registry.unmatched_message()}", file=sys.stderr)
    return _default
