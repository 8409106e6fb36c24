"""Live runtime: the two processes of the paper (Fig. 2) on a sensor stream in wall-clock time.

The **feature process** is the caller's process (this module): it reads a `Source` (data/sources.py), gives
each frame the base pose at its time, takes the next frame from the `CameraScheduler`
whenever it is free (newest frame per camera, weighted round-robin), runs the
`Pipeline` (feature extraction + inference) and hands predictions to the observer hook
`on_frame_processed` and to an optional callback. The **learning process** is a child
started with the 'spawn' context (`learning_process.py`): it runs the `Learner` (score,
supervision and mission graphs, trainer) at `learning.train_rate` steps per wall-clock
second. What they send each other is typed (`messages.py`).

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

import multiprocessing as mp
import os
import queue
import signal
import time
from collections import Counter, defaultdict
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ...config import Config
from ...core.errors import PluginError, WvnError
from ...core.types import Frame, FrameEvent, RobotState
from ...data.sources import Source
from ...learning.model_file import build_model, save_model
from ...pipeline.build import build_pipeline
from ...report import metrics as schema
from ..run import SIGNALS, Ledger, RunOutputs, StopSignals, failure_message, step_event
from ..scheduler import CameraScheduler, FramePoser
from . import learning_process
from . import messages as msg
from .learning_process import POLL, STOP_TIMEOUT

LEARNER_QUEUE = 16  # messages to the learning process (a frame ~0.1 MB; states go in batches)
RESULT_QUEUE = 8  # messages back (weights, training steps, the final report)
START_TIMEOUT = 180.0  # s for the learning process to import torch and build the learner
STATE_TIMEOUT = 30.0  # s a batch of states may wait for room before the learner counts as stuck
WAITING_FRAMES = 50  # frames waiting for odometry at or after their time, at most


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
        self.config, self.source = config, source
        self.outputs = RunOutputs(out)
        self.out = self.outputs.path
        self.on_prediction, self.duration, self.send_images = on_prediction, duration, send_images
        self.threads = {"feature": feature_threads or config.runtime.threads or os.cpu_count() or 1,
                        "learner": learner_threads}
        self._threads_before = torch.get_num_threads()
        runtime = config.runtime.model_copy(update={"threads": self.threads["feature"]})
        self.pipeline = build_pipeline(config.model_copy(update={"runtime": runtime}))  # sets the threads
        self.cameras = dict(source.cameras)
        self.scheduler = CameraScheduler({name: cam.weight for name, cam in self.cameras.items()})
        self.ledger = Ledger()
        self.framer = FramePoser(self.ledger.skip, max_waiting=WAITING_FRAMES)
        self.model = build_model(self.pipeline.backbone.dim, config.learning).to(self.pipeline.device).eval()
        self.process: mp.process.BaseProcess | None = None
        self._context = mp.get_context("spawn")
        self._to_learner: mp.queues.Queue | None = None
        self._from_learner: mp.queues.Queue | None = None
        self._states: list[RobotState] = []  # to send with the next batch
        self._stop: str | None = None  # why the loop ends early: "SIGINT", "SIGTERM", "duration", ...
        self._signals = StopSignals()
        self._ready = False
        self.learner_report: msg.LearnerReport | None = None
        self.steps_synced = 0  # trainer steps of the weights in self.model
        self.counts: Counter[str] = Counter()
        self.per_camera: dict[str, Counter] = defaultdict(Counter)
        self.training: dict[str, list] = defaultdict(list)  # curves from the forwarded steps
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
        self.process = ctx.Process(target=learning_process.main, name="wvn-learner", daemon=True, args=(
            self.config, score, self.source.robot, self.cameras, self.pipeline.backbone.dim, str(self.out),
            self.source.name, self.threads["learner"], self._to_learner, self._from_learner))
        try:
            self.process.start()
            ready = self._receive(msg.Ready, START_TIMEOUT)
        except BaseException:
            self._end_process()
            raise
        assert isinstance(ready, msg.Ready)
        self.model.load_state_dict(msg.tensors(ready.weights))  # the learner's seeded initial weights
        self._ready = True

    def _receive(self, kind: type, timeout: float) -> msg.FromLearner:
        """Wait for a message of `kind`, handling the others; LiveError when the process dies or times out."""
        deadline = time.monotonic() + timeout
        while True:
            message = self._get(POLL)
            if isinstance(message, kind):
                return message
            if message is None and time.monotonic() > deadline:
                raise LiveError(f"the learning process (pid {self.learner_pid}) sent no '{kind.__name__.lower()}' within "
                                f"{timeout:.0f} s although it is alive; it was stopped")

    def _get(self, timeout: float) -> msg.FromLearner | None:
        """One message from the learning process, handled; None when none came. Checks that it lives."""
        try:
            message = self._from_learner.get(timeout=timeout) if timeout > 0 else self._from_learner.get_nowait()
        except queue.Empty:
            if not (self.process.is_alive() or self.learner_report is not None):
                self._died()
            return None
        self._handle(message)
        return message

    def _handle(self, message: msg.FromLearner) -> None:
        if isinstance(message, msg.Weights):
            self.steps_synced = message.steps
            self.model.load_state_dict(msg.tensors(message.weights))
            self.counts["weight_syncs"] += 1
        elif isinstance(message, msg.Steps):
            for step in message.steps:
                for key in ("step", "t", "loss_total", "loss_trav", "loss_reco", "threshold"):
                    self.training[key].append(getattr(step, key))
                self._observers("on_training_step", event=step_event(step))
        elif isinstance(message, msg.Done):
            self.learner_report = message.report
            if message.report.stopped_by != "request" and self._stop is None:
                self._stop = f"the learning process received {message.report.stopped_by}"
        elif isinstance(message, msg.Failed):
            raise LiveError(f"the learning process (pid {self.learner_pid}) failed: {message.error}") \
                from RemoteTraceback(message.traceback)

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
                self._to_learner.put(msg.States(batch), timeout=POLL)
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
                self._to_learner.put(msg.Stop(), timeout=STATE_TIMEOUT)
            except queue.Full:
                self._get(0)
                raise LiveError(f"the learning process (pid {self.process.pid}) took no stop request for "
                                f"{STATE_TIMEOUT:.0f} s; it was stopped") from None
            self._receive(msg.Done, STOP_TIMEOUT)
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
            with self._signals:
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
        self.outputs.write_metrics(metrics)
        self.outputs.write_report(metrics, self.pipeline.registry)
        if error is not None:
            raise error
        return metrics.model_dump()

    def _loop(self, started: float) -> bool:
        """Until the source ends (True), the duration passes or something stops the run (False)."""
        rate = self.config.runtime.max_frame_rate
        next_slot = started
        while True:
            self._receive_events(0.0)
            while self._get(0) is not None:  # weights, steps; raises if the learner died
                pass
            now = time.monotonic()
            self._stop = self._stop or self._signals.requested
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
                self.ledger.timings["inference"].append((time.perf_counter() - start) * 1000)
        except Exception as exc:
            self._plugin_failed(frame, exc)
            return
        self.ledger.succeeded("frames")
        self.counts["frames_processed"] += 1
        self.per_camera[frame.camera]["processed"] += 1
        if prediction is not None:
            self.counts["frames_inferred"] += 1
            self.per_camera[frame.camera]["inferred"] += 1
        sent = self.cameras[frame.camera].use_for_training and self._send_frame(frame, extraction)
        for stage, ms in extraction.timings_ms.items():
            self.ledger.timings[stage].append(ms)
        self.ledger.timings["frame"].append((time.perf_counter() - begin) * 1000)
        event = FrameEvent(frame=frame, segments=extraction.segments.count, prediction=prediction,
                           added_to_mission=sent, timings_ms=dict(extraction.timings_ms))
        self._observers("on_frame_processed", event=event)
        if self.on_prediction is not None:
            self.on_prediction(event)

    def _send_frame(self, frame: Frame, extraction) -> bool:
        segments = extraction.segments
        assert frame.T_world_base is not None  # the FramePoser posed it
        message = msg.ExtractedFrame(frame.t, frame.camera, frame.T_world_base.matrix,
                                     segments.map.detach().cpu().numpy().astype(np.int16),
                                     segments.embeddings.detach().to("cpu", torch.float32).numpy(),
                                     extraction.image if self.send_images else None)
        try:
            self._to_learner.put_nowait(message)
        except queue.Full:
            self.ledger.skip("learner_busy", f"{frame.source or frame.camera} at t = {frame.t} s: the learning "
                                       f"process had {LEARNER_QUEUE} messages waiting")
            return False
        self.counts["frames_sent"] += 1
        self.per_camera[frame.camera]["sent"] += 1
        return True

    def _plugin_failed(self, frame: Frame, exc: BaseException) -> None:
        message = failure_message(frame.source or frame.camera, frame.t, exc)
        why = self.ledger.failed("frames", message, exc, self.config.runtime.on_plugin_error)
        if why is not None:
            raise PluginError(f"stopping the live run ({why}); last failure: {message}") from exc

    def _observers(self, hook: str, **kwargs) -> None:
        self.ledger.observed(self.pipeline.registry.notify(hook, **kwargs))

    def _save_last_weights(self) -> str:
        """The learning process is gone: keep what it handed over last; says what was kept."""
        if not self.counts["weight_syncs"]:
            return f"it handed over no trained weights, so no {self.outputs.model.name} was written"
        try:
            save_model(self.outputs.model, self.config, self.model, self.steps_synced, self.source.name)
        except WvnError as exc:
            return f"the weights it handed over last could not be saved either: {exc}"
        return f"{self.outputs.model} holds the weights it handed over last ({self.steps_synced} training steps)"

    # --- outputs -------------------------------------------------------------------------------

    def metrics(self, finished: bool, error: BaseException | None) -> schema.RunMetrics:
        report, c = self.learner_report, self.counts
        skipped = self.ledger.skipped + Counter(self.source.skipped) + Counter(report.skipped if report else {})
        details = self.ledger.details_dict()
        for cause, messages in (report.skip_details if report else {}).items():
            details[cause] = details.get(cause, []) + messages
        training = report.training if report else schema.Training(**self.training, steps=self.steps_synced)
        timings = {**self.ledger.timing_stats(), **(report.timings_ms if report else {})}
        return schema.RunMetrics(
            **schema.header(), runtime="live", source=self.source.name, config=self.config.model_dump(),
            finished=finished,
            interrupted=self._stop in SIGNALS or (self._stop or "").startswith("the learning"),
            stopped_by="end of source" if finished else (self._stop if error is None else "error"),
            error=None if error is None else f"{type(error).__name__}: {error}",
            frames=schema.Frames(seen=c["frames_received"], processed=c["frames_processed"],
                                 inferred=c["frames_inferred"], added_to_mission=report.frames_added if report else 0,
                                 superseded=self.scheduler.superseded, sent_to_learner=c["frames_sent"],
                                 per_camera={name: dict(counts) for name, counts in self.per_camera.items()}),
            states=c["states"], weight_syncs=c["weight_syncs"], skipped=dict(skipped), skip_details=details,
            mission=report.mission if report else schema.Mission(), training=training,
            threshold=report.threshold if report else float(self.model.threshold),
            timings_ms=timings,
            throughput=schema.Throughput(
                wall_s=self.wall_s, frames_per_s=c["frames_processed"] / self.wall_s if self.wall_s > 0 else None,
                training_steps_per_s=report.steps_per_s if report else None),
            processes={"feature": schema.Process(pid=os.getpid(), threads=self.threads["feature"]),
                       "learner": schema.Process(pid=self.learner_pid, threads=self.threads["learner"],
                                                 exitcode=self.process.exitcode if self.process else None)},
        )


def run_live(config: Config, source: Source, out: str | Path, **kwargs) -> dict:
    """Run the live runtime on `source` until it ends; see `LiveRun` for the keyword arguments."""
    return LiveRun(config, source, out, **kwargs).run()
