"""Live runtime: the two processes of the paper (Fig. 2) on a sensor stream in wall-clock time.

The **feature process** is the caller's process (this module): it reads a `Source` (data/sources.py), gives
each frame the base pose at its time, takes the next frame from the `CameraScheduler`
whenever it is free (newest frame per camera, weighted round-robin), runs the
`Pipeline` (feature extraction + inference) and hands predictions to the observer hook
`on_frame_processed` and to an optional callback. The **learning process** is a child
started with the 'spawn' context (`learning_process.py`): it runs the `Learner` (score,
supervision and mission graphs, trainer) at `learning.train_rate` steps per wall-clock
second; the feature process supervises it through `supervisor.py` (every wait bounded,
every death named). What they send each other is typed (`messages.py`).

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

import math
import os
import queue
import sys
import threading
import time
from collections import Counter, defaultdict, deque
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ...config import Config
from ...core.errors import PluginError, WvnError
from ...core.types import Frame, FrameEvent, RobotState, RunStartedEvent
from ...data.sources import Source
from ...learning.model_file import build_model, load_model, save_model
from ...pipeline.build import build_observers, build_pipeline
from ...report import metrics as schema
from ..run import SIGNALS, Ledger, RunOutputs, StopSignals, failure_message, step_event
from ..scheduler import CameraScheduler, FramePoser
from . import messages as msg
from .learning_process import POLL
from .supervisor import LEARNER_QUEUE, LiveError, Supervisor

WAITING_FRAMES = 50  # frames waiting for odometry at or after their time, at most


@dataclass(frozen=True)
class LiveStatus:
    """Where a live run stands (`LiveRun.status()`)."""

    steps: int  # training steps the learning process has reported
    loss: float | None  # the last step's total loss
    threshold: float  # of the weights inference uses now
    paused: bool  # learning paused (`pause_learning`)
    model: str | None  # the model file inference uses (`load_model`); None: the learner's weights
    frames_received: int
    frames_processed: int
    states: int
    skipped: dict[str, int]  # the feature process's and the source's causes so far
    learner_pid: int | None


class LiveRun:
    """One live run. ``LiveRun(...).run()`` (or `run_live`) returns the metrics it wrote.

    `start()` launches the learning process and waits until it is ready (`run` calls it
    if needed); `learner_pid` is then known. `on_prediction(event)` is called in this
    process for every processed frame (a `FrameEvent`); an exception it raises stops
    the run cleanly and is re-raised. `duration`: wall-clock seconds after which to stop.
    `progress_period`: every this many wall-clock seconds a line on stderr says how far the run is
    (frames, training steps, threshold, recording time); None: silent. `wvn live` prints one every 10 s.
    Torch threads: `feature_threads` (default ``runtime.threads``, else every core) and
    `learner_threads` (1); measured in docs/live.md.
    """

    def __init__(self, config: Config, source: Source, out: str | Path, *,
                 on_prediction: Callable[[FrameEvent], None] | None = None, duration: float | None = None,
                 feature_threads: int | None = None, learner_threads: int = 1, send_images: bool = False,
                 overwrite: bool = False, progress_period: float | None = None):
        if not isinstance(source, Source):
            raise LiveError(f"source {source!r} does not implement wvn_plugins.data.sources.Source (name, robot, "
                            "cameras, skipped, start, get, finished, close); feed a QueueSource instead")
        if duration is not None and not duration > 0:
            raise LiveError(f"duration = {duration!r}; expected seconds > 0 (or None: until the source ends)")
        if progress_period is not None and not progress_period > 0:
            raise LiveError(f"progress_period = {progress_period!r}; expected seconds > 0 (or None: no progress)")
        self.progress_period = progress_period
        if learner_threads < 1 or (feature_threads is not None and feature_threads < 1):
            raise LiveError(f"feature_threads = {feature_threads}, learner_threads = {learner_threads}; "
                            "expected at least 1 thread per process")
        self.config, self.source = config, source
        self.outputs = RunOutputs(out, overwrite=overwrite)
        self.out = self.outputs.path
        try:
            self._set_up(on_prediction, duration, feature_threads, learner_threads, send_images)
        except BaseException:
            self.outputs.abandon()  # a run that cannot start leaves no empty folder behind
            raise

    def _set_up(self, on_prediction, duration, feature_threads, learner_threads, send_images) -> None:
        config, source = self.config, self.source
        self.on_prediction, self.duration, self.send_images = on_prediction, duration, send_images
        self.threads = {"feature": feature_threads or config.runtime.threads or os.cpu_count() or 1,
                        "learner": learner_threads}
        self._threads_before = torch.get_num_threads()
        runtime = config.runtime.model_copy(update={"threads": self.threads["feature"]})
        self.pipeline = build_pipeline(config.model_copy(update={"runtime": runtime}))  # sets the threads
        self.observers = build_observers(config, self.pipeline.registry)
        self.cameras = dict(source.cameras)
        self.scheduler = CameraScheduler({name: cam.weight for name, cam in self.cameras.items()})
        self.ledger = Ledger()
        self.framer = FramePoser(self.ledger.skip, max_waiting=WAITING_FRAMES)
        self.model = build_model(self.pipeline.backbone.dim, config.learning).to(self.pipeline.device).eval()
        self._states: list[RobotState] = []  # to send with the next batch
        self._stop: str | None = None  # why the loop ends early: "SIGINT", "SIGTERM", "duration", ...
        self._signals = StopSignals()
        self.steps_synced = 0  # trainer steps of the weights in self.model
        self.counts: Counter[str] = Counter()
        self.per_camera: dict[str, Counter] = defaultdict(Counter)
        self.training: dict[str, list] = defaultdict(list)  # curves from the forwarded steps
        self.wall_s = 0.0
        self._requests: queue.SimpleQueue[tuple[Callable[..., None], tuple, Future]] = queue.SimpleQueue()
        self._saving: deque[Future] = deque()  # save requests the learning process has not answered yet
        self._learned: dict | None = None  # the learner's latest weights while a loaded model infers
        self.paused = False
        self.loaded: str | None = None
        self._loop_thread: int | None = None
        self._ended = False  # the model file inference uses instead of the learner's weights
        self.t_start: float | None = None  # the first stamp the source gave: times a person reads count from it
        self._last_t: float | None = None  # the latest one
        score = self.pipeline.registry.get("score", config.score.name)
        self.learning_process = Supervisor((config, score, source.robot, self.cameras, self.pipeline.backbone.dim,
                                             str(self.out), source.name, self.threads["learner"],
                                             self.observers.active), self._handle)

    @property
    def running(self) -> bool:
        """Both processes run and the loop serves control requests (`status`, `save_model`, ...)."""
        return self._loop_thread is not None

    @property
    def learner_pid(self) -> int | None:
        return self.learning_process.pid

    @property
    def learner_report(self) -> msg.LearnerReport | None:
        return self.learning_process.report

    # --- the learning process -------------------------------------------------------------

    def start(self) -> None:
        if self.learning_process.started:
            return
        try:
            ready = self.learning_process.start()
        except BaseException:
            self.outputs.abandon()
            raise
        self.model.load_state_dict(msg.tensors(ready.weights))  # the learner's seeded initial weights

    def _handle(self, message: msg.FromLearner) -> None:
        """Keep what the learning process sent: weights to infer with, training steps, why it stopped."""
        if isinstance(message, msg.Weights):
            self.steps_synced = message.steps
            if self.loaded is None:
                self.model.load_state_dict(msg.tensors(message.weights))
            else:  # a loaded model infers: keep the learner's weights for when learning resumes
                self._learned = message.weights
            self.counts["weight_syncs"] += 1
        elif isinstance(message, msg.Saved) and self._saving:
            future = self._saving.popleft()
            if message.error is None:
                future.set_result(message.steps)
            else:
                future.set_exception(LiveError(f"the learning process could not save {message.path}: "
                                               f"{message.error}"))
        elif isinstance(message, msg.Steps):
            for step in message.steps:
                for key in ("step", "t", "loss_total", "loss_trav", "loss_reco", "threshold"):
                    self.training[key].append(getattr(step, key))
                self._observers("on_training_step", event=step_event(step))
        elif isinstance(message, msg.MissionUpdate):
            self._observers("on_mission_updated", event=message.event)
        elif isinstance(message, msg.Done):
            if message.report.stopped_by != "request" and self._stop is None:
                self._stop = f"the learning process received {message.report.stopped_by}"

    def _send_states(self) -> None:
        if not self._states:
            return
        batch, self._states = self._states, []
        self.learning_process.send(msg.States(batch))

    def _stop_learner(self) -> None:
        """Ask the learning process to finish, write model.pt and report; wait for the report."""
        if self.learner_report is None:
            self._send_states()
        self.learning_process.stop()

    # --- control, from any thread but the run's own (a ROS node's services) ---------------------

    def save_model(self, path: str | Path, timeout: float = 30.0) -> int:
        """Have the learning process write its model as it is now to `path`; returns its training steps."""
        path = Path(path).absolute()
        return self._call(self._request_save, path, False, timeout=timeout)

    def save_checkpoint(self, path: str | Path, timeout: float = 60.0) -> int:
        """Have the learning process write its whole state as it is now (model, optimiser, supervision and
        mission graphs, score: `Learner.state_dict()`, kind `learning_process.CHECKPOINT`) to `path`; returns
        its training steps. A live run does not resume from it (a sensor stream cannot be rewound): it is the
        learner as it stood, for inspection or to build a `Learner` from (`Learner.load_state_dict`)."""
        path = Path(path).absolute()
        return self._call(self._request_save, path, True, timeout=timeout)

    def pause_learning(self, paused: bool = True, timeout: float = 10.0) -> None:
        """Pause (or resume) training steps. Resuming also returns inference from a loaded model to the
        learner's weights."""
        self._call(self._request_pause, bool(paused), timeout=timeout)

    def load_model(self, path: str | Path, timeout: float = 30.0) -> None:
        """Infer with the model file at `path` (one `wvn run` or `save_model` wrote) and pause learning,
        until `pause_learning(False)`."""
        config, model, _ = load_model(path)  # here: a bad file is the caller's error, not the run's
        if config.backbone.name != self.config.backbone.name or model.dim != self.model.dim:
            raise LiveError(f"model '{path}' was trained on features of backbone '{config.backbone.name}' "
                            f"(dimension {model.dim}); this run's backbone '{self.config.backbone.name}' gives "
                            f"dimension {self.model.dim}")
        self._call(self._request_load, str(path), model.state_dict(), timeout=timeout)

    def status(self, timeout: float = 10.0) -> LiveStatus:
        """Where the run stands, taken between two frames."""
        return self._call(self._request_status, timeout=timeout)

    def _call(self, action: Callable[..., None], *args: Any, timeout: float) -> Any:
        """Run `action(future, *args)` in the run's loop; wait for the result it sets."""
        if self._loop_thread == threading.get_ident():
            raise LiveError("LiveRun control methods are for other threads (the run's own would wait for itself)")
        if not self.running:
            raise LiveError("the live run has ended" if self._ended else "the live run is not running yet (its "
                            "learning process is starting)")
        future: Future = Future()
        self._requests.put((action, args, future))
        if self._ended:  # raced with the end of the run
            self._end_requests()
        try:
            return future.result(timeout)
        except TimeoutError:
            raise LiveError(f"the live run did not answer within {timeout:g} s (has it started?)") from None

    def _serve_requests(self) -> None:
        while True:
            try:
                action, args, future = self._requests.get_nowait()
            except queue.Empty:
                return
            if not future.set_running_or_notify_cancel():
                continue
            try:
                action(future, *args)
            except Exception as exc:  # answered, not raised: the run goes on
                if not future.done():
                    future.set_exception(exc)

    def _request_save(self, future: Future, path: Path, whole: bool) -> None:
        self.learning_process.send(msg.Save(str(path), checkpoint=whole))
        self._saving.append(future)

    def _request_pause(self, future: Future, paused: bool) -> None:
        self.learning_process.send(msg.Pause(paused))
        self.paused = paused
        if not paused and self.loaded is not None:
            self.loaded = None
            if self._learned is not None:
                self.model.load_state_dict(msg.tensors(self._learned))
                self._learned = None
        future.set_result(None)

    def _request_load(self, future: Future, path: str, state_dict: dict) -> None:
        if self.loaded is None:
            self._learned = msg.arrays(self.model.state_dict())
        self.model.load_state_dict(state_dict)
        self.loaded = path
        self._request_pause(Future(), True)
        future.set_result(None)

    def _request_status(self, future: Future) -> None:
        losses = self.training["loss_total"]
        future.set_result(LiveStatus(
            steps=self.training["step"][-1] if self.training["step"] else 0,
            loss=losses[-1] if losses else None, threshold=float(self.model.threshold), paused=self.paused,
            model=self.loaded, frames_received=self.counts["frames_received"],
            frames_processed=self.counts["frames_processed"], states=self.counts["states"],
            skipped=dict(self.ledger.skipped + Counter(dict(self.source.skipped))), learner_pid=self.learner_pid))

    def _end_requests(self) -> None:
        ended = LiveError("the live run has ended")
        while self._saving:
            self._saving.popleft().set_exception(ended)
        while True:
            try:
                self._requests.get_nowait()[2].set_exception(ended)
            except queue.Empty:
                return

    # --- the feature process ----------------------------------------------------------------

    def run(self) -> dict:
        error: BaseException | None = None
        started = time.monotonic()
        try:
            self.start()
            self._observers("on_run_started", event=RunStartedEvent(
                out_dir=str(self.out), resumed=False, runtime="live", config=self.config.model_dump(),
                cameras=dict(self.cameras), robot=self.source.robot, t_start=None))
            started = time.monotonic()
            self._loop_thread = threading.get_ident()
            with self._signals:
                self.source.start()
                finished = self._loop(started)
                self.wall_s = time.monotonic() - started  # the run itself, without the stop
                self._stop_learner()
        except BaseException as exc:
            error = exc
            if self.learning_process.ready and not isinstance(exc, (LiveError, KeyboardInterrupt)):
                try:  # this process failed: the learning process still saves its model
                    self._stop_learner()
                except (WvnError, OSError):
                    pass
            finished = False
        finally:
            self.wall_s = self.wall_s or time.monotonic() - started
            self._loop_thread, self._ended = None, True
            self._end_requests()
            self.source.close()
            self.pipeline.close()
            self.learning_process.end()
            torch.set_num_threads(self._threads_before)
        if isinstance(error, LiveError) and self.learner_report is None:
            error.args = (f"{error}; {self._save_last_weights()}",)
        metrics = self.metrics(finished, error)
        self.outputs.write_metrics(metrics)
        self.outputs.write_report(metrics, self.observers)
        if error is not None:
            raise error
        return metrics.model_dump()

    def _loop(self, started: float) -> bool:
        """Until the source ends (True), the duration passes or something stops the run (False)."""
        rate = self.config.runtime.max_frame_rate
        next_slot = started
        next_progress = started + (self.progress_period or math.inf)
        while True:
            self._receive_events(0.0)
            while self.learning_process.poll(0) is not None:  # weights, steps; raises if the learner died
                pass
            self._serve_requests()
            now = time.monotonic()
            if now >= next_progress:
                print(self.progress_line(now - started), file=sys.stderr, flush=True)
                next_progress += self.progress_period or math.inf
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

    def progress_line(self, elapsed: float) -> str:
        """How far the run is: frames processed (and their rate) of those received, the recording time of the
        latest event, the training steps forwarded so far and, once there are any, the threshold."""
        c, steps = self.counts, self.training.get("step", [])
        line = (f"live {elapsed:.0f} s: {c['frames_processed']} frames processed "
                f"({c['frames_processed'] / elapsed if elapsed > 0 else 0:.1f}/s) of {c['frames_received']} received")
        if self.t_start is not None and self._last_t is not None:
            line += f", recording time {self._last_t - self.t_start:.1f} s"
        line += f", {steps[-1] if steps else 0} training steps"
        if steps:
            line += f", threshold {self.training['threshold'][-1]:.2f}"
        return line

    def _receive_events(self, timeout: float) -> None:
        """Take what the source has (waiting up to `timeout` for the first event) and send the states."""
        for n in range(10_000):
            event = self.source.get(timeout if n == 0 else 0.0)
            if event is None:
                break
            if self.t_start is None:
                self.t_start = event.t
            self._last_t = event.t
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
                           added_to_mission=sent, timings_ms=dict(extraction.timings_ms),
                           segment_map=extraction.segments.map.cpu().numpy() if self.observers.active else None,
                           threshold=float(self.model.threshold))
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
        if not self.learning_process.offer(message):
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
        self.ledger.observed(self.observers.notify(hook, **kwargs))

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
            **schema.header(), runtime="live", source=self.source.name, t_start=self.t_start,
            config=self.config.model_dump(),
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
                                                 exitcode=self.learning_process.exitcode)},
        )


def run_live(config: Config, source: Source, out: str | Path, **kwargs) -> dict:
    """Run the live runtime on `source` until it ends; see `LiveRun` for the keyword arguments."""
    return LiveRun(config, source, out, **kwargs).run()
