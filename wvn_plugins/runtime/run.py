"""What every run keeps and writes; the replay and the live runtime share it.

- `Ledger`: skips by cause (the first MAX_DETAILS messages of each kept), timings per
  stage, the mission curve, and the plugin-failure policy: with
  ``runtime.on_plugin_error: skip`` a frame or state a plugin fails on is skipped and
  counted, but MAX_CONSECUTIVE_PLUGIN_ERRORS in a row mean the pipeline is broken, not
  the input: the run stops.
- `StopSignals`: SIGINT and SIGTERM ask a run to stop at its next safe point.
- `RunOutputs`: the output folder (claimed before a run starts: `claim_folder`), its
  file names, and writing them atomically.
"""

from __future__ import annotations

import fnmatch
import shutil
import signal
import threading
from collections import Counter, defaultdict
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..core import checkpoint
from ..core.files import CHECKPOINT, CURVES, METRICS, MODEL
from ..core.errors import CheckpointError, PluginError, RecordingError, WvnError
from ..core.types import LOSS_KEYS, MissionEvent, RobotState, RunSummary, TrainingStepEvent
from ..data.recording import skipped_row_cause, unreadable_cause
from ..plugin.boundary import check_skipped
from ..report.metrics import RunMetrics, TimingStats, Training

if TYPE_CHECKING:
    from ..learning.learner import Learner
    from ..learning.supervision import Footprint
    from ..learning.trainer import StepResult
    from ..plugin.observers import Observers

MAX_CONSECUTIVE_PLUGIN_ERRORS = 20  # then the pipeline is broken, not the frame: stop
MAX_DETAILS = 20  # skip messages kept per cause
SIGNALS = ("SIGINT", "SIGTERM")


class Ledger:
    """Skips, timings, the mission curve and failures in a row of one run (or one process of it)."""

    def __init__(self) -> None:
        self.skipped: Counter[str] = Counter()
        self.details: defaultdict[str, list[str]] = defaultdict(list)
        self.timings: defaultdict[str, list[float]] = defaultdict(list)
        self.mission_curve: defaultdict[str, list] = defaultdict(list)
        self.in_a_row: Counter[str] = Counter()  # failures in a row per stream: "frames", "states"
        self.next_mission_sample: float | None = None

    def skip(self, cause: str, message: str) -> None:
        self.skipped[cause] += 1
        if len(self.details[cause]) < MAX_DETAILS:
            self.details[cause].append(message)

    def failed(self, stream: str, message: str, exc: BaseException, policy: str) -> str | None:
        """A plugin (or the input) failed on one item of `stream`: skip it; returns why the run must stop, if it must."""
        self.skip(failure_cause(exc), message)
        self.in_a_row[stream] += 1
        if policy == "stop":
            return "runtime.on_plugin_error is 'stop'"
        if self.in_a_row[stream] >= MAX_CONSECUTIVE_PLUGIN_ERRORS:
            return f"{self.in_a_row[stream]} {stream} in a row failed"
        return None

    def succeeded(self, stream: str) -> None:
        self.in_a_row[stream] = 0

    def observed(self, problems: list[str]) -> None:
        """Observers that raised (`PluginRegistry.notify`): counted, never fatal."""
        for problem in problems:
            self.skip("observer_error", problem)

    def recording_problem(self, error: RecordingError) -> None:
        """A row the lenient reader skipped on opening the recording."""
        self.skip(skipped_row_cause(error), str(error))

    def unreadable(self, error: RecordingError) -> None:
        """An event the recording could not deliver while streaming."""
        self.skip(unreadable_cause(error), str(error))

    def admit(self, state: RobotState, last_t: float | None, where: str) -> bool:
        """A state in time order goes to the learner; one before the previous state is skipped (the score
        needs time order; e.g. a clock reset)."""
        if last_t is not None and state.t < last_t:
            self.skip("state_time_backwards", f"{where}: state at t = {state.t} s is before the previous state "
                                              f"at t = {last_t} s; skipped")
            return False
        return True

    def sample_mission(self, t: float | None, learner: Learner, observed: bool = False) -> MissionEvent | None:
        """Once a second of the run's clock: the mission curve, and the heap handed back to the OS. `observed`:
        returns what observers get then (`on_mission_updated`); None between samples or when not `observed`."""
        if t is None or (self.next_mission_sample is not None and t < self.next_mission_sample):
            return None
        learner.release_memory()
        mission = learner.mission
        self.mission_curve["t"].append(t)
        self.mission_curve["nodes"].append(len(mission))
        self.mission_curve["valid_nodes"].append(len(mission.valid_ids))
        self.next_mission_sample = t + 1.0
        footprints = learner.take_footprints()  # taken either way: they must not pile up unobserved
        return mission_event(t, learner, footprints) if observed else None

    def timing_stats(self) -> dict[str, TimingStats]:
        """Milliseconds per stage: median, mean, p90, count."""
        return {stage: timing_stats(values) for stage, values in self.timings.items() if values}

    def details_dict(self) -> dict[str, list[str]]:
        return {cause: list(messages) for cause, messages in self.details.items()}


def failure_cause(exc: BaseException) -> str:
    """A plugin's own error (or bug) is 'plugin_error'; any other WvnError means the input was bad."""
    return "plugin_error" if isinstance(exc, PluginError) or not isinstance(exc, WvnError) else "bad_frame"


def failure_message(where: str, t: float, exc: BaseException) -> str:
    return f"{where} at t = {t} s: {type(exc).__name__}: {exc}"


def learner_skips(learner: Learner) -> Counter[str]:
    """What the learner skipped, with the score plugin's own skips as 'score_<cause>'."""
    skipped = Counter(learner.skipped)
    try:
        score_skipped = check_skipped(learner.score_label, learner.score)
    except PluginError:  # counted as a plugin_error where it went wrong; its counts are lost
        score_skipped = {}
    for cause, n in score_skipped.items():
        if n:
            skipped[f"score_{cause}"] += n
    return skipped


def training_section(learner: Learner, **extra) -> Training:
    """The learner's curves (one entry per step) and counts as metrics.json has them."""
    curves = {key: list(learner.curves.get(key, [])) for key in ("step", "t", "loss_total", "loss_trav", "loss_reco",
                                                              "threshold")}
    return Training(**{**curves, **extra}, steps=learner.trainer.steps,
                    threshold_unchanged_steps=learner.threshold_kept)


def mission_event(t: float, learner: Learner, footprints: list[Footprint]) -> MissionEvent:
    """The mission graph's nodes now and `footprints`, those added since the last event."""
    nodes = learner.mission.nodes
    return MissionEvent(
        t=t, node_positions=np.array([n.pinhole.T_world_camera.translation for n in nodes]).reshape(-1, 3),
        node_labels=np.array([n.painted_label for n in nodes], dtype=np.float32),
        footprints=np.array([f.polygon for f in footprints]).reshape(-1, 4, 3),
        footprint_tau=np.array([f.tau for f in footprints], dtype=np.float32))


def step_event(step: StepResult) -> TrainingStepEvent:
    losses = dict(zip(LOSS_KEYS, (step.loss_total, step.loss_trav, step.loss_reco)))
    return TrainingStepEvent(step=step.step, t=step.t, threshold=step.threshold, losses=losses)


def timing_stats(values: list[float]) -> TimingStats:
    a = np.asarray(values)
    return TimingStats(median=float(np.median(a)), mean=float(a.mean()), p90=float(np.percentile(a, 90)),
                       count=len(a))


class StopSignals:
    """In the block, SIGINT and SIGTERM ask the run to stop at its next safe point: `requested` names the
    first one; a second one interrupts at once (KeyboardInterrupt). Signals can only be caught in the main
    thread; elsewhere they are left alone."""

    def __init__(self) -> None:
        self.requested: str | None = None
        self._previous: dict = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for name in SIGNALS:
                self._previous[name] = signal.signal(getattr(signal, name), self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for name, previous in self._previous.items():
            signal.signal(getattr(signal, name), previous)
        self._previous = {}

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested is not None:
            raise KeyboardInterrupt
        self.requested = signal.Signals(signum).name


RUN_FILES = (MODEL, METRICS, CHECKPOINT)  # a folder holding one of these holds a run's outputs


def claim_folder(path: Path, *, overwrite: bool = False, markers: tuple[str, ...] = RUN_FILES,
                 keep: tuple[str, ...] = (), option: str = "--out") -> Path | None:
    """Make `path` the folder a run writes into, empty but for `keep`; returns the outermost folder this call
    created (None: it existed), for `release_folder`.

    A folder that already holds files is refused: the new run's files would sit beside the
    old one's (an old run's overlays beside new metrics). With `overwrite` an earlier wvn
    output folder (it holds one of `markers`) is emptied first; any other folder is never
    emptied. `markers` may be patterns ("*_trav.png"). `keep`: names the caller put there itself (a
    study cell's cell.json).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise CheckpointError(f"{option} '{path}' is a file; expected a new or empty folder")
    held = sorted(p.name for p in path.iterdir() if p.name not in keep) if path.is_dir() else []
    if held and not overwrite:
        shown = ", ".join(held[:5]) + (", ..." if len(held) > 5 else "")
        raise CheckpointError(f"{option} '{path}' already holds files ({shown}); a new run there would mix its "
                              "outputs with theirs. Choose a new or empty folder, or add --overwrite to replace "
                              "an earlier run's outputs")
    if held:
        if not any(fnmatch.fnmatchcase(name, marker) for name in held for marker in markers):
            raise CheckpointError(f"{option} '{path}' holds files that no wvn run wrote (none of "
                                  f"{', '.join(markers)}); --overwrite replaces only an earlier run's outputs. "
                                  "Choose a new or empty folder")
        for name in held:
            entry = path / name
            shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
    created = next((p for p in reversed([path, *path.parents]) if not p.exists()), None)
    try:
        checkpoint.check_writable(path)
    except CheckpointError:
        release_folder(path, created)
        raise
    return created


def release_folder(path: Path, created: Path | None) -> None:
    """A run that failed to start leaves no folder behind: the empty folders from `path` up to `created` (the
    outermost one its claim made) are removed; a folder something was written into stays."""
    if created is None:
        return
    for folder in [Path(path), *Path(path).parents]:
        try:
            folder.rmdir()
        except OSError:  # not empty, or already gone
            return
        if folder == created:
            return


class RunOutputs:
    """A run's output folder: claimed when the run is set up (`claim_folder`), written atomically at its end.

    `claimed`: the folder is this run's already (a resumed run's; the live learning process writing beside
    its feature process), so its files are expected.
    `abandon()`: the run failed to start; the folder goes if this run created it and wrote nothing.
    """

    def __init__(self, out: str | Path, *, overwrite: bool = False, claimed: bool = False,
                 keep: tuple[str, ...] = ()):
        self.path = Path(out)
        if claimed:
            checkpoint.check_writable(self.path)
            self.created: Path | None = None
        else:
            self.created = claim_folder(self.path, overwrite=overwrite, keep=keep)

    def abandon(self) -> None:
        release_folder(self.path, self.created)

    @property
    def model(self) -> Path:
        return self.path / MODEL

    @property
    def checkpoint(self) -> Path:
        return self.path / CHECKPOINT

    def write_metrics(self, metrics: RunMetrics) -> None:
        checkpoint.write_text_atomic(self.path / METRICS, metrics.to_json())

    def write_report(self, metrics: RunMetrics, observers: Observers) -> list[str]:
        """The learning curves, then the observers' `on_run_finished` (returns their failures); metrics.json and
        the model come first."""
        from ..report import plots  # matplotlib: never imported by the live learning process

        try:
            plots.save_learning_curves(self.path / CURVES, metrics)
        except OSError as exc:
            raise CheckpointError(f"cannot write '{self.path / CURVES}': {exc.strerror or exc}; "
                                  f"{self.model} and {METRICS} are written") from exc
        return observers.notify("on_run_finished", summary=RunSummary(out_dir=str(self.path),
                                                                      metrics=metrics.model_dump()))
