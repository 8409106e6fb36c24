"""The plugin surface: every hook a plugin may implement.

A plugin is a module (or object) named by an entry point in the group ``wvn_plugins``.
It implements any of these hooks with ``@hookimpl``. Registration hooks receive a
`register` callback and call it once per class they provide (classes derive from the
slot's base class: `Backbone`, `Subsampler`, `Score`, `InferenceMode`, `Mapper`,
`Planner`, `Follower`, `Observer`).

Observer hooks are called as a run goes with an event (`RunStartedEvent`, `FrameEvent`,
`TrainingStepEvent`, `MissionEvent`, `NavigationStepEvent`, `RunSummary`); implementing one in a module is all a
logger needs, and such a module observer runs in every run unless the config says
``observers: {ENTRY_POINT_NAME: {enabled: false}}``::

    from wvn_plugins import hookimpl

    @hookimpl
    def on_training_step(event):
        print(event.step, event.losses["total"])

An observer with parameters, or one that should run only where asked for, is an
`Observer` class registered with `register_observers` (interfaces.py).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

import pluggy

if TYPE_CHECKING:  # annotations only: the navigation plugins import `hookimpl` without torch
    from ..core.types import (FrameEvent, MissionEvent, NavigationStepEvent, RunStartedEvent, RunSummary,
                              TrainingStepEvent)
    from .interfaces import Backbone, InferenceMode, Observer, Score, Subsampler
    from .navigation import Follower, Mapper, Planner

PROJECT = "wvn_plugins"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def register_backbones(register: Callable[[type[Backbone]], None]) -> None:
    """Call ``register(cls)`` for each `Backbone` subclass this plugin provides."""


@hookspec
def register_subsamplers(register: Callable[[type[Subsampler]], None]) -> None:
    """Call ``register(cls)`` for each `Subsampler` subclass this plugin provides."""


@hookspec
def register_scores(register: Callable[[type[Score]], None]) -> None:
    """Call ``register(cls)`` for each `Score` subclass this plugin provides."""


@hookspec
def register_inference_modes(register: Callable[[type[InferenceMode]], None]) -> None:
    """Call ``register(cls)`` for each `InferenceMode` subclass this plugin provides."""


@hookspec
def register_mappers(register: Callable[[type[Mapper]], None]) -> None:
    """Call ``register(cls)`` for each `Mapper` subclass this plugin provides."""


@hookspec
def register_planners(register: Callable[[type[Planner]], None]) -> None:
    """Call ``register(cls)`` for each `Planner` subclass this plugin provides."""


@hookspec
def register_followers(register: Callable[[type[Follower]], None]) -> None:
    """Call ``register(cls)`` for each `Follower` subclass this plugin provides."""


@hookspec
def register_observers(register: Callable[[type[Observer]], None]) -> None:
    """Call ``register(cls)`` for each `Observer` subclass this plugin provides (configured under `observers:`)."""


@hookspec
def on_run_started(event: RunStartedEvent) -> None:
    """A run is set up: its output folder, whether it resumes, its cameras, robot and config."""


@hookspec
def on_frame_processed(event: FrameEvent) -> None:
    """A camera frame went through feature extraction (and inference)."""


@hookspec
def on_training_step(event: TrainingStepEvent) -> None:
    """The trainer made one optimisation step."""


@hookspec
def on_mission_updated(event: MissionEvent) -> None:
    """Once a second of recording time: the mission graph's nodes and the footprints added since."""


@hookspec
def on_navigation_step(event: NavigationStepEvent) -> None:
    """`wvn navigate`: one step of the closed loop: the robot's pose, its goal, the map, the planned path, the command."""


@hookspec
def on_run_finished(summary: RunSummary) -> None:
    """A run ended and wrote its outputs (`summary.metrics` is its metrics.json, docs/metrics.md)."""
