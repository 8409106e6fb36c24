"""Live runtime: the two processes of the paper (Fig. 2) on a sensor stream in wall-clock time.

The **feature process** is the caller's process: it reads a `Source` (sources.py), gives
each frame the base pose at its time, takes the next frame from the `CameraScheduler`
whenever it is free (newest frame per camera, weighted round-robin), runs the
`Pipeline` (feature extraction + inference) and hands predictions to the observer hook
`on_frame_processed` and to an optional callback. The **learning process** is a child
started with the 'spawn' context: it runs the `Learner` (score, supervision and mission
graphs, trainer) at `learning.train_rate` steps per wall-clock second.

    feature process  --[states, extracted frames]-->  learning process
                     <--[weights every weight_sync_period s, training steps, report]--

Frames go as segment map (int16), embeddings and pose; the resized image only with
``send_images=True``. Weights are the model's state_dict (which carries the confidence
statistics and the threshold) as numpy arrays, so nothing depends on shared memory
that a killed process could leave behind. Both queues are bounded: a frame the learning
process has no room for is dropped (drop-newest, counted as ``learner_busy``); states
wait for room, a bounded time, while the learning process is alive.

Shutdown: at the end of the source, after `duration`, on SIGINT/SIGTERM (the first one:
a second one aborts), or when the caller's callback raises, the feature process asks the
learning process to stop; it flushes the score, writes ``model.pt`` (the format of
`wvn run`, which `wvn predict` loads) and reports; the feature process then writes
``metrics.json`` and ``learning_curves.png``. When the learning process dies or raises,
the feature process stops, writes ``model.pt`` from the last weights it received and
raises `LiveError` naming the process, its pid and its exit code or exception. When the
feature process dies, the learning process notices within 50 ms, writes ``model.pt``
and ``metrics.json`` itself, says so on stderr and exits with status 1.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue
import signal
import sys
import threading
import time
import traceback
from collections import Counter, defaultdict
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ..core import checkpoint
from ..config import Config
from ..core.errors import PluginError, WvnError
from ..core.geometry import Pose
from ..learning.learner import CURVE_KEYS, Learner, save_model
from ..core.model import TraversabilityModel
from ..pipeline.build import build_pipeline, construct, resolve_device
from .scheduler import CameraScheduler, FramePoser
from ..data.sources import Source
from ..core.types import Frame, FrameEvent, RobotState, RunSummary, Segments, TrainingStepEvent

MODEL = "model.pt"  # SPEC section 6: what `wvn run` writes and `wvn predict` loads
LEARNER_QUEUE = 16  # messages to the learning process (a frame ~0.1 MB; states go in batches)
RESULT_QUEUE = 8  # messages back (weights, training steps, the final report)
START_TIMEOUT = 180.0  # s for the learning process to import torch and build the learner
STOP_TIMEOUT = 60.0  # s for it to write model.pt and report after being asked to stop
STATE_TIMEOUT = 30.0  # s a batch of states may wait for room before the learner counts as stuck
POLL = 0.05  # s: the longest either process blocks without checking on the other
WAITING_FRAMES = 50  # frames waiting for odometry at or after their time, at most
SIGNALS = {getattr(signal, name): name for name in ("SIGINT", "SIGTERM")}


class LiveError(WvnError):
    """A process of the live runtime died, hung or raised; the message names which and how."""


class RemoteTraceback(Exception):
    """The traceback of an exception raised in the learning process (shown with ``wvn --debug``)."""

    def __str__(self) -> str:
        return "\n" + self.args[0]


class LiveRun:
    """One live run. ``LiveRun(...).run()`` (or `run_live`) returns the metrics it wrote.

    `start()` launches the learning process and waits until it is ready (`run` calls it
    if needed); `learner_pid` is then known. `on_prediction(event)` is called in this
    process for every processed frame (a `FrameEvent`); an exception it raises stops
    the run cleanly and is re-raised. `duration`: wall-clock seconds after which to stop.
    Torch threads: `feature_threads` (default ``runtime.threads``, else every core) and
    `learner_threads` (1); measured in docs/live.md.
    """

    def __init__(self, config: Config, source: Source, out: str | Path, *,
                 on_prediction: Callable[[FrameEvent], None] | None = None, duration: float | None = None,
                 feature_threads: int | None = None, learner_threads: int = 1, send_images: bool = False):
        if not isinstance(source, Source):
            raise LiveError(f"source {source!r} does not implement wvn_plugins.data.sources.Source (name, robot, "
                            "cameras, skipped, start, get, finished, close); feed a QueueSource instead")
        if duration is not None and not duration > 0:
            raise LiveError(f"duration = {duration!r}; expected seconds > 0 (or None: until the source ends)")
        if learner_threads < 1 or (feature_threads is not None and feature_threads < 1):
            raise LiveError(f"feature_threads = {feature_threads}, learner_threads = {learner_threads}; "
                            "expected at least 1 thread per process")
        self.config, self.source, self.out = config, source, Path(out)
        self.on_prediction, self.duration, self.send_images = on_prediction, duration, send_images
        checkpoint.check_writable(self.out)
        self.threads = {"feature": feature_threads or config.runtime.threads or os.cpu_count() or 1,
                        "learner": learner_threads}
        self._threads_before = torch.get_num_threads()
        runtime = config.runtime.model_copy(update={"threads": self.threads["feature"]})
        self.pipeline = build_pipeline(config.model_copy(update={"runtime": runtime}))  # sets the threads
        self.cameras = dict(source.cameras)
        self.scheduler = CameraScheduler({name: cam.weight for name, cam in self.cameras.items()})
        self.framer = FramePoser(self._skip, max_waiting=WAITING_FRAMES)
        learning = config.learning
        self.model = TraversabilityModel(self.pipeline.backbone.dim, learning.hidden, learning.confidence,
                                         learning.k_sigma).to(self.pipeline.device).eval()
        self.process: mp.process.BaseProcess | None = None
        self._context = mp.get_context("spawn")
        self._to_learner = self._from_learner = None
        self._states: list[RobotState] = []  # to send with the next batch
        self._stop: str | None = None  # why the loop ends early: "SIGINT", "SIGTERM", ...
        self._signals = 0
        self._ready = False
        self.learner_report: dict | None = None
        self.steps_synced = 0  # trainer steps of the weights in self.model
        self.counts: Counter[str] = Counter()
        self.per_camera: dict[str, Counter] = defaultdict(Counter)
        self.skipped: Counter[str] = Counter()
        self.details: dict[str, list[str]] = defaultdict(list)
        self.timings: dict[str, list[float]] = defaultdict(list)
        self.training: dict[str, list] = defaultdict(list)  # curves from the forwarded steps
        self.consecutive_errors = 0
        self.wall_s = 0.0

    @property
    def learner_pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    # --- the learning process -------------------------------------------------------------

    def start(self) -> None:
        if self.process is not None:
            return
        ctx = self._context
        self._to_learner, self._from_learner = ctx.Queue(LEARNER_QUEUE), ctx.Queue(RESULT_QUEUE)
        score = self.pipeline.registry.get("score", self.config.score.name)
        self.process = ctx.Process(target=_learner_main, name="wvn-learner", daemon=True, args=(
            self.config, score, self.source.robot, self.cameras, self.pipeline.backbone.dim, str(self.out),
            self.source.name, self.threads["learner"], self._to_learner, self._from_learner))
        try:
            self.process.start()
            message = self._receive("ready", START_TIMEOUT)
        except BaseException:
            self._end_process()
            raise
        self.model.load_state_dict(_tensors(message[2]))  # the learner's seeded initial weights
        self._ready = True

    def _receive(self, kind: str, timeout: float):
        """Wait for a message of `kind`, handling the others; LiveError when the process dies or times out."""
        deadline = time.monotonic() + timeout
        while True:
            message = self._get(POLL)
            if message is not None and message[0] == kind:
                return message
            if message is None and time.monotonic() > deadline:
                raise LiveError(f"the learning process (pid {self.process.pid}) sent no '{kind}' within "
                                f"{timeout:.0f} s although it is alive; it was stopped")

    def _get(self, timeout: float):
        """One message from the learning process, handled; None when none came. Checks that it lives."""
        try:
            message = self._from_learner.get(timeout=timeout) if timeout > 0 else self._from_learner.get_nowait()
        except queue.Empty:
            if not (self.process.is_alive() or self.learner_report is not None):
                self._died()
            return None
        self._handle(message)
        return message

    def _handle(self, message) -> None:
        kind = message[0]
        if kind == "weights":
            _, self.steps_synced, state = message
            self.model.load_state_dict(_tensors(state))
            self.counts["weight_syncs"] += 1
        elif kind == "steps":
            for step in message[1]:
                for key, value in step.items():
                    self.training[key].append(value)
                self._observers("on_training_step", event=TrainingStepEvent(
                    step=step["step"], t=step["t"], threshold=step["threshold"],
                    losses={"total": step["loss_total"], "trav": step["loss_trav"], "reco": step["loss_reco"]}))
        elif kind == "done":
            self.learner_report = message[1]
            if message[1]["stopped_by"] != "request" and self._stop is None:
                self._stop = f"the learning process received {message[1]['stopped_by']}"
        elif kind == "error":
            raise LiveError(f"the learning process (pid {self.process.pid}) failed: {message[1]}") \
                from RemoteTraceback(message[2])

    def _died(self) -> None:
        """The learning process ended: fine if it reported, else a LiveError saying how it ended."""
        self.process.join(timeout=1.0)
        while self.learner_report is None:  # its last words may have reached the pipe just before it ended
            try:
                self._handle(self._from_learner.get_nowait())
            except queue.Empty:
                break
        if self.learner_report is not None:
            return
        code = self.process.exitcode
        how = (f"was killed by {signal.Signals(-code).name}" if code is not None and code < 0
               else f"exited with status {code}" if code is not None else "is gone")
        hint = "" if self._ready else (
            " before it was ready (its own error is printed above; a script that starts a live run must do so "
            "under `if __name__ == '__main__':`, as multiprocessing's spawn requires)")
        raise LiveError(f"the learning process (pid {self.process.pid}) {how}{hint}")

    def _send_states(self) -> None:
        if not self._states:
            return
        batch, self._states = self._states, []
        deadline = time.monotonic() + STATE_TIMEOUT
        while self.learner_report is None:  # else it stopped on its own (SIGTERM) and reads no more
            try:
                self._to_learner.put(("states", batch), timeout=POLL)
                return
            except queue.Full:
                self._get(0)  # also: raises if it died
                if time.monotonic() > deadline:
                    raise LiveError(f"the learning process (pid {self.process.pid}) took no message for "
                                    f"{STATE_TIMEOUT:.0f} s although it is alive; it was stopped") from None

    def _stop_learner(self) -> None:
        """Ask the learning process to finish, write model.pt and report; wait for the report."""
        if self.learner_report is None:
            self._send_states()
            try:
                self._to_learner.put(("stop",), timeout=STATE_TIMEOUT)
            except queue.Full:
                self._get(0)
                raise LiveError(f"the learning process (pid {self.process.pid}) took no stop request for "
                                f"{STATE_TIMEOUT:.0f} s; it was stopped") from None
            self._receive("done", STOP_TIMEOUT)
        self.process.join(timeout=10.0)

    def _end_process(self) -> None:
        """Make sure the learning process is gone and no queue thread can block this process's exit."""
        if self.process is not None and self.process.pid is not None:
            if self.process.is_alive():
                self.process.terminate()
                self.process.join(timeout=5.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(timeout=5.0)
        for q in (self._to_learner, self._from_learner):
            if q is not None:
                q.cancel_join_thread()
                q.close()

    # --- the feature process ----------------------------------------------------------------

    def run(self) -> dict:
        error: BaseException | None = None
        started = time.monotonic()
        try:
            self.start()
            started = time.monotonic()
            with _stop_on_signals(self._on_signal):
                self.source.start()
                finished = self._loop(started)
                self.wall_s = time.monotonic() - started  # the run itself, without the stop
                self._stop_learner()
        except BaseException as exc:
            error = exc
            if self._ready and not isinstance(exc, (LiveError, KeyboardInterrupt)):
                try:  # this process failed: the learning process still saves its model
                    self._stop_learner()
                except (WvnError, OSError):
                    pass
            finished = False
        finally:
            self.wall_s = self.wall_s or time.monotonic() - started
            self.source.close()
            self.pipeline.close()
            self._end_process()
            torch.set_num_threads(self._threads_before)
        if isinstance(error, LiveError) and self.learner_report is None:
            error.args = (f"{error}; {self._save_last_weights()}",)
        metrics = self.metrics(finished, error)
        (self.out / "metrics.json").write_text(json.dumps(metrics, indent=1))
        from ..report import plots as report  # matplotlib: not imported by the learning process

        report.save_learning_curves(self.out / "learning_curves.png", metrics)
        self.pipeline.registry.notify("on_run_finished", summary=RunSummary(out_dir=str(self.out), metrics=metrics))
        if error is not None:
            raise error
        return metrics

    def _on_signal(self, name: str) -> None:
        self._signals += 1
        if self._signals > 1:
            raise KeyboardInterrupt  # a second signal: stop now
        self._stop = name

    def _loop(self, started: float) -> bool:
        """Until the source ends (True), the duration passes or something stops the run (False)."""
        rate = self.config.runtime.max_frame_rate
        next_slot = started
        while True:
            self._receive_events(0.0)
            while self._get(0) is not None:  # weights, steps; raises if the learner died
                pass
            now = time.monotonic()
            if self._stop is not None or (self.duration is not None and now - started >= self.duration):
                self._stop = self._stop or "duration"
                return False
            if rate is None or now >= next_slot:
                frame = self.scheduler.next()
                if frame is not None:
                    self._process(frame)
                    next_slot = max(next_slot, now) + (1.0 / rate if rate else 0.0)
                    continue
            if self.source.finished:
                self._offer(self.framer.flush())
                if not self.scheduler.pending:
                    self._send_states()
                    return True
                continue
            self._receive_events(min(POLL, max(0.0, next_slot - now)) if self.scheduler.pending else POLL)

    def _receive_events(self, timeout: float) -> None:
        """Take what the source has (waiting up to `timeout` for the first event) and send the states."""
        for n in range(10_000):
            event = self.source.get(timeout if n == 0 else 0.0)
            if event is None:
                break
            if isinstance(event, Frame):
                self._add_frame(event)
                continue
            self.counts["states"] += 1
            self._states.append(event)
            self._offer(self.framer.add_state(event))
        self._send_states()

    def _add_frame(self, frame: Frame) -> None:
        self.counts["frames_received"] += 1
        self.per_camera[frame.camera]["received"] += 1
        self._offer(self.framer.add_frame(frame))

    def _offer(self, frames: list[Frame]) -> None:
        for frame in frames:
            self.scheduler.offer(frame)

    def _process(self, frame: Frame) -> None:
        begin = time.perf_counter()
        cfg = self.config.runtime
        try:
            extraction = self.pipeline.extractor(frame.image, frame.source or f"{frame.camera} at t = {frame.t}")
            prediction = None
            if self.counts["frames_processed"] % cfg.infer_every == 0:
                start = time.perf_counter()
                prediction = self.pipeline.predict(self.model, extraction, frame.image.shape[:2])
                self.timings["inference"].append((time.perf_counter() - start) * 1000)
        except Exception as exc:
            self._plugin_failed(frame, exc)
            return
        self.consecutive_errors = 0
        self.counts["frames_processed"] += 1
        self.per_camera[frame.camera]["processed"] += 1
        if prediction is not None:
            self.counts["frames_inferred"] += 1
            self.per_camera[frame.camera]["inferred"] += 1
        sent = self.cameras[frame.camera].use_for_training and self._send_frame(frame, extraction)
        for stage, ms in extraction.timings_ms.items():
            self.timings[stage].append(ms)
        self.timings["frame"].append((time.perf_counter() - begin) * 1000)
        event = FrameEvent(frame=frame, segments=extraction.segments.count, prediction=prediction,
                           added_to_mission=sent, timings_ms=dict(extraction.timings_ms))
        self._observers("on_frame_processed", event=event)
        if self.on_prediction is not None:
            self.on_prediction(event)

    def _send_frame(self, frame: Frame, extraction) -> bool:
        segments = extraction.segments
        message = ("frame", frame.t, frame.camera, frame.T_world_base.matrix,
                   segments.map.detach().cpu().numpy().astype(np.int16),
                   segments.embeddings.detach().to("cpu", torch.float32).numpy(),
                   extraction.image if self.send_images else None)
        try:
            self._to_learner.put_nowait(message)
        except queue.Full:
            self._skip("learner_busy", f"{frame.source or frame.camera} at t = {frame.t} s: the learning "
                                       f"process had {LEARNER_QUEUE} messages waiting")
            return False
        self.counts["frames_sent"] += 1
        self.per_camera[frame.camera]["sent"] += 1
        return True

    def _plugin_failed(self, frame: Frame, exc: BaseException) -> None:
        cause = "plugin_error" if isinstance(exc, PluginError) or not isinstance(exc, WvnError) else "bad_frame"
        message = f"{frame.source or frame.camera} at t = {frame.t} s: {type(exc).__name__}: {exc}"
        self._skip(cause, message)
        self.consecutive_errors += 1
        policy = self.config.runtime.on_plugin_error
        from .replay import MAX_CONSECUTIVE_PLUGIN_ERRORS
        if policy == "stop" or self.consecutive_errors >= MAX_CONSECUTIVE_PLUGIN_ERRORS:
            why = "runtime.on_plugin_error is 'stop'" if policy == "stop" else \
                f"{self.consecutive_errors} frames in a row failed"
            raise PluginError(f"stopping the live run ({why}); last failure: {message}") from exc

    def _observers(self, hook: str, **kwargs) -> None:
        for problem in self.pipeline.registry.notify(hook, **kwargs):
            self._skip("observer_error", problem)

    def _skip(self, cause: str, message: str) -> None:
        from .replay import MAX_DETAILS

        self.skipped[cause] += 1
        if len(self.details[cause]) < MAX_DETAILS:
            self.details[cause].append(message)

    def _save_last_weights(self) -> str:
        """The learning process is gone: keep what it handed over last; says what was kept."""
        if not self.counts["weight_syncs"]:
            return f"it handed over no trained weights, so no {MODEL} was written"
        try:
            save_model(self.out / MODEL, self.config, self.model, self.steps_synced, self.source.name)
        except WvnError as exc:
            return f"the weights it handed over last could not be saved either: {exc}"
        return f"{self.out / MODEL} holds the weights it handed over last ({self.steps_synced} training steps)"

    # --- outputs -------------------------------------------------------------------------------

    def metrics(self, finished: bool, error: BaseException | None) -> dict:
        learner = self.learner_report or {}
        skipped = Counter(self.skipped)
        skipped.update(self.source.skipped)
        skipped.update(learner.get("skipped", {}))
        training = dict(learner.get("training") or {**self.training, "steps": self.steps_synced})
        timings = {stage: _stats(values) for stage, values in self.timings.items()}
        timings.update(learner.get("timings_ms", {}))
        c = self.counts
        return {
            "source": self.source.name,
            "config": self.config.model_dump(),
            "processes": {"feature": {"pid": os.getpid(), "threads": self.threads["feature"]},
                          "learner": {"pid": self.learner_pid, "threads": self.threads["learner"],
                                      "exitcode": self.process.exitcode if self.process else None}},
            "frames": {"received": c["frames_received"], "processed": c["frames_processed"],
                       "inferred": c["frames_inferred"], "sent_to_learner": c["frames_sent"],
                       "superseded": self.scheduler.superseded,
                       "per_camera": {name: dict(counts) for name, counts in self.per_camera.items()}},
            "states": c["states"],
            "weight_syncs": c["weight_syncs"],
            "skipped": dict(skipped),
            "skip_details": dict(self.details),
            "mission": learner.get("mission", {}),
            "training": training,
            "threshold": learner.get("threshold", float(self.model.threshold)),
            "timings_ms": timings,
            "throughput": {"wall_s": self.wall_s,
                           "frames_per_s": c["frames_processed"] / self.wall_s if self.wall_s > 0 else None,
                           "training_steps_per_s": learner.get("steps_per_s")},
            "finished": finished,
            "interrupted": self._stop in SIGNALS.values() or (self._stop or "").startswith("the learning"),
            "stopped_by": "end of source" if finished else (self._stop if error is None else "error"),
            "error": None if error is None else f"{type(error).__name__}: {error}",
        }


def run_live(config: Config, source: Source, out: str | Path, **kwargs) -> dict:
    """Run the live runtime on `source` until it ends; see `LiveRun` for the keyword arguments."""
    return LiveRun(config, source, out, **kwargs).run()


def summary(metrics: dict, out: Path) -> str:
    """The few lines printed at the end of a live run."""
    f, tr, t = metrics["frames"], metrics["training"], metrics["timings_ms"]
    cams = ", ".join(f"{name} {c.get('processed', 0)}/{c.get('received', 0)}"
                     for name, c in f["per_camera"].items())
    skipped = ", ".join(f"{n} {k}" for k, n in sorted(metrics["skipped"].items()))
    lines = [f"{metrics['stopped_by']}: {f['received']} frames received, {f['processed']} processed "
             f"({cams}), {f['sent_to_learner']} sent to the learner" + (f"; skipped {skipped}" if skipped else "")]
    mission = metrics["mission"]
    lines.append(f"mission: {mission.get('nodes', '?')} nodes, {mission.get('valid_nodes', '?')} valid; "
                 f"{tr.get('steps', 0)} training steps; {metrics['weight_syncs']} weight hand-overs; "
                 f"threshold {metrics['threshold']:.3f}")
    per = ", ".join(f"{k} {t[k]['median']:.1f}" for k in ("frame", "backbone", "subsampler", "inference",
                                                          "training_step") if t.get(k))
    fps, sps = metrics["throughput"]["frames_per_s"], metrics["throughput"]["training_steps_per_s"]
    lines.append(f"speed: {fps or 0:.2f} frames/s, {sps or 0:.2f} training steps/s over "
                 f"{metrics['throughput']['wall_s']:.1f} s; median ms: {per}")
    lines.append(f"wrote: {out / MODEL}, {out / 'metrics.json'}, {out / 'learning_curves.png'}")
    return "\n".join(lines)


# --- the learning process ------------------------------------------------------------------------


def _learner_main(config: Config, score_info, robot, cameras, dim: int, out: str, source: str, threads: int,
                  inbox, outbox) -> None:
    """Entry point of the spawned learning process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the feature process decides
    stop_signal: list[str] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop_signal.append("SIGTERM"))
    torch.set_num_threads(threads)
    try:
        device = resolve_device(config.runtime.device)
        learner = Learner(config, robot, cameras, dim, construct(score_info, config, device), device)
        outbox.put(("ready", os.getpid(), _arrays(learner.model.state_dict())))
        code = _LearnerLoop(config, learner, Path(out), source, threads, inbox, outbox, stop_signal).run()
    except BaseException as exc:
        outbox.put(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
        outbox.close()
        if mp.parent_process().is_alive():
            outbox.join_thread()  # the message must reach the pipe before this process ends
        else:
            outbox.cancel_join_thread()  # nobody would read it: never block on exit
        sys.exit(1)
    sys.exit(code)


class _LearnerLoop:
    def __init__(self, config: Config, learner: Learner, out: Path, source: str, threads: int, inbox, outbox,
                 stop_signal: list[str]):
        self.config, self.learner, self.out, self.source = config, learner, out, source
        self.threads, self.inbox, self.outbox, self.stop_signal = threads, inbox, outbox, stop_signal
        self.parent = mp.parent_process()
        self.started = time.monotonic()
        self.counts: Counter[str] = Counter()
        self.step_ms: list[float] = []
        self.steps_out: list[dict] = []  # training steps not yet forwarded
        self.mission_curve: dict[str, list] = defaultdict(list)

    def now(self) -> float:
        return time.monotonic() - self.started

    def run(self) -> int:
        period = self.config.runtime.weight_sync_period
        next_sync = next_sample = 0.0
        synced_steps = 0
        learner, step_period = self.learner, 1.0 / self.config.learning.train_rate
        while True:
            if not self.parent.is_alive():
                return self._orphaned()
            if self.stop_signal:
                self._finish(self.stop_signal[0])
                return 0
            now = self.now()
            due = learner.next_step if learner.next_step is not None else now
            try:
                message = self.inbox.get(timeout=min(POLL, max(0.0, due - now))) if due > now \
                    else self.inbox.get_nowait()
            except queue.Empty:
                message = None
            while message is not None:
                if message[0] == "stop":
                    self._finish("request")
                    return 0
                self._handle(message)
                if self.now() >= due:
                    break
                try:
                    message = self.inbox.get_nowait()
                except queue.Empty:
                    message = None
            now = self.now()
            if learner.next_step is not None and now - learner.next_step > step_period:  # fell behind:
                self.counts["steps_missed"] += int((now - learner.next_step) / step_period)  # do not catch up
                learner.next_step = now
            begin = time.perf_counter()
            for result in learner.train_until(now):
                self.step_ms.append((time.perf_counter() - begin) * 1000)
                self.steps_out.append({key: getattr(result, key) for key in CURVE_KEYS})
                begin = time.perf_counter()
            if self.steps_out and self._offer(("steps", self.steps_out)):
                self.steps_out = []
            if now >= next_sync:
                steps = learner.trainer.steps
                if steps > synced_steps and self._offer(("weights", steps, _arrays(learner.model.state_dict()))):
                    synced_steps = steps
                    self.counts["syncs_sent"] += 1
                next_sync = now + period
            if now >= next_sample:
                learner.release_memory()
                mission = learner.mission
                for key, value in (("t", now), ("nodes", len(mission)), ("valid_nodes", len(mission.valid_ids))):
                    self.mission_curve[key].append(value)
                next_sample = now + 1.0

    def _handle(self, message) -> None:
        if message[0] == "states":
            for state in message[1]:
                self.learner.add_state(state)
            self.counts["states"] += len(message[1])
            return
        _, t, camera, matrix, seg_map, embeddings, image = message
        segments = Segments(map=torch.from_numpy(seg_map), embeddings=torch.from_numpy(embeddings))
        self.counts["frames"] += 1
        self.counts["frames_added"] += self.learner.add_frame(t, camera, Pose(matrix), image, segments)

    def _offer(self, message) -> bool:
        try:
            self.outbox.put_nowait(message)
            return True
        except queue.Full:  # the feature process is busy with a frame: try again later
            self.counts[f"{message[0]}_deferred"] += 1
            return False

    def _finish(self, stopped_by: str) -> None:
        self.learner.finish()
        save_model(self.out / MODEL, self.config, self.learner.model, self.learner.trainer.steps, self.source)
        if self.steps_out:
            self.outbox.put(("steps", self.steps_out), timeout=STOP_TIMEOUT)
        self.outbox.put(("done", {**self.report(), "stopped_by": stopped_by}), timeout=STOP_TIMEOUT)

    def _orphaned(self) -> int:
        """The feature process is gone: keep what was learned, say so, stop."""
        self.outbox.cancel_join_thread()  # nobody reads it any more: never block on exit
        error = f"the feature process (pid {self.parent.pid}) is gone (killed or crashed)"
        try:
            self.learner.finish()
            save_model(self.out / MODEL, self.config, self.learner.model, self.learner.trainer.steps, self.source)
            (self.out / "metrics.json").write_text(json.dumps({
                "source": self.source, "error": f"LiveError: {error}", "finished": False, "interrupted": False,
                "stopped_by": "error", **self.report()}, indent=1))
            kept = f"the learning process (pid {os.getpid()}) wrote {self.out / MODEL} " \
                   f"({self.learner.trainer.steps} training steps) and stops"
        except Exception as exc:  # the last thing it does: say what went wrong instead of a traceback
            kept = f"the learning process (pid {os.getpid()}) could not save its model: {type(exc).__name__}: {exc}"
        print(f"wvn live: error: {error}; {kept}", file=sys.stderr, flush=True)
        return 1

    def report(self) -> dict:
        learner, wall = self.learner, self.now()
        mission = learner.mission
        skipped = Counter(learner.skipped)
        for cause, n in getattr(learner.score, "skipped", {}).items():
            if n:
                skipped[f"score_{cause}"] += n
        if self.counts["steps_missed"]:
            skipped["training_steps_missed"] = self.counts["steps_missed"]
        per_camera = Counter(node.camera for node in mission.nodes)
        times = learner.curves.get("t", [])
        return {
            "pid": os.getpid(), "threads": self.threads, "wall_s": wall,
            "states": self.counts["states"], "frames": self.counts["frames"],
            "mission": {"nodes": len(mission), "valid_nodes": len(mission.valid_ids),
                        "nodes_per_camera": dict(per_camera), "curve": dict(self.mission_curve)},
            "training": {**{k: list(v) for k, v in learner.curves.items()}, "steps": learner.trainer.steps,
                         "threshold_kept": learner.threshold_kept, "syncs_sent": self.counts["syncs_sent"]},
            "threshold": float(learner.model.threshold),
            "steps_per_s": (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else None,  # while training
            "timings_ms": {"training_step": _stats(self.step_ms)} if self.step_ms else {},
            "skipped": dict(skipped),
        }


# --- helpers ----------------------------------------------------------------------------------


def _stats(values: list[float]) -> dict:
    from .replay import _stats  # the same statistics as wvn run's; loads late in the learning process

    return _stats(values)


def _arrays(state_dict: dict) -> dict:
    return {k: v.detach().cpu().numpy() for k, v in state_dict.items()}


def _tensors(arrays: dict) -> dict:
    return {k: torch.from_numpy(v) for k, v in arrays.items()}


class _stop_on_signals:
    """SIGINT and SIGTERM call `handler(name)` instead of killing the run (main thread only)."""

    def __init__(self, handler: Callable[[str], None]):
        self.handler, self.previous = handler, {}

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for signum, name in SIGNALS.items():
                self.previous[signum] = signal.signal(signum, lambda s, f, name=name: self.handler(name))
        return self

    def __exit__(self, *exc) -> None:
        for signum, previous in self.previous.items():
            signal.signal(signum, previous)
