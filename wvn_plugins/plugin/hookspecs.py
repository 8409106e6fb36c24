"""The plugin surface: every hook a plugin may implement.

A plugin is a module (or object) named by an entry point in the group ``wvn_plugins``.
It implements any of these hooks with ``@hookimpl``. Registration hooks receive a
`register` callback and call it once per class they provide (classes derive from the
slot's base class in `wvn_plugins.plugin.interfaces`). Observer hooks are called as the
pipeline runs; implementing one is all a logger or a dashboard needs::

    from wvn_plugins import hookimpl

    @hookimpl
    def on_training_step(event):
        print(event.step, event.losses["total"])
"""

import pluggy

PROJECT = "wvn_plugins"
hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def register_backbones(register):
    """Call ``register(cls)`` for each `Backbone` subclass this plugin provides."""


@hookspec
def register_subsamplers(register):
    """Call ``register(cls)`` for each `Subsampler` subclass this plugin provides."""


@hookspec
def register_scores(register):
    """Call ``register(cls)`` for each `Score` subclass this plugin provides."""


@hookspec
def register_inference_modes(register):
    """Call ``register(cls)`` for each `InferenceMode` subclass this plugin provides."""


@hookspec
def on_frame_processed(event):
    """A camera frame went through feature extraction (and inference): a `FrameEvent`."""


@hookspec
def on_training_step(event):
    """The trainer made one optimisation step: a `TrainingStepEvent`."""


@hookspec
def on_run_finished(summary):
    """A run ended and wrote its outputs: a `RunSummary`."""
