"""Replay: a recording on a simulated clock, deterministic (studies, tests, offline analysis).

States and frames are taken in time order. Each frame gets the base pose interpolated
at its own time, waits its turn in the camera scheduler, goes through feature
extraction, may become a mission node, and is scored by an inference copy of the model
that receives the trained weights every `weight_sync_period` seconds of recording
time, as in the live runtime. Training steps are due at `train_rate` per second of
recording time; they run while the next frame's segmentation (started beside its
backbone) finishes and its segments are pooled, on the core those leave free, so a step
may see the states of up to one frame period after its time (at most TRAINING_LAG), much
as the live learning process gets states in batches. Weights are handed over only after
every step due has run. The whole mission is checkpointed every `checkpoint_period`
wall-clock seconds and at exit; ``resume=True`` continues from the checkpoint.

What cannot be used is skipped, counted by cause in ``metrics.json["skipped"]`` and
shown in the summary: frames that do not decode, frames without a pose (odometry gap),
frames or states going back in time, non-finite velocities, frames a plugin failed on.
"""

from __future__ import annotations

import copy
import json
import signal
import statistics
import time
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..core import checkpoint
from ..report import plots as report
from ..config import Config, validate
from ..core.errors import CheckpointError, PluginError, RecordingError, WvnError
from ..report.evaluate import score_frame
from ..core.threads import one_torch_thread, torch_threads
from ..learning.learner import Learner, save_model
from ..pipeline.build import Pipeline, build_pipeline
from ..data.recording import Recording
from .scheduler import CameraScheduler, FramePoser
from ..core.types import Frame, FrameEvent, RobotState, RunSummary, TrainingStepEvent

CHECKPOINT = "checkpoint.pt"
MODEL = "model.pt"
MAX_CONSECUTIVE_PLUGIN_ERRORS = 20  # then the pipeline is broken, not the frame: stop
MAX_DETAILS = 20  # skip messages kept per cause
TRAINING_LAG = 0.5  # s of recording: training steps wait at most this long for a frame to run beside


@dataclass
class ReplayState:
    """Everything of a replay besides the learner's own state: all of it goes into checkpoints."""

    events_done: int = 0
    clock: float | None = None
    next_sync: float | None = None
    next_frame_slot: float | None = None  # with runtime.max_frame_rate
    next_mission_sample: float | None = None
    next_evaluation: float | None = None
    frames_seen: int = 0
    frames_processed: int = 0
    frames_inferred: int = 0
    frames_added: int = 0
    consecutive_errors: int = 0  # frames in a row a plugin failed on
    consecutive_state_errors: int = 0  # states in a row the score failed on
    skipped: Counter = field(default_factory=Counter)
    details: dict = field(default_factory=lambda: defaultdict(list))
    timings: dict = field(default_factory=lambda: defaultdict(list))
    evaluation: dict = field(default_factory=lambda: defaultdict(list))
    mission_curve: dict = field(default_factory=lambda: defaultdict(list))
    overlays_done: int = 0
    wall_s: float = 0.0
    finished: bool = False

    def skip(self, cause: str, message: str) -> None:
        self.skipped[cause] += 1
        if len(self.details[cause]) < MAX_DETAILS:
            self.details[cause].append(message)

    def to_state(self) -> dict:
        state = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for key in ("skipped", "details", "timings", "evaluation", "mission_curve"):
            state[key] = {k: (list(v) if isinstance(v, list) else v) for k, v in state[key].items()}
        return state

    @classmethod
    def from_state(cls, state: dict) -> ReplayState:
        out = cls(**{k: v for k, v in state.items()
                     if k not in ("skipped", "details", "timings", "evaluation", "mission_curve")})
        out.skipped = Counter(state["skipped"])
        for key in ("details", "timings", "evaluation", "mission_curve"):
            setattr(out, key, defaultdict(list, {k: list(v) for k, v in state[key].items()}))
        return out


class Replay:
    def __init__(self, config: Config, recording: str | Path, out: str | Path, *, progress: bool = True,
                 stop_at: float | None = None):
        self.config = config
        self.out = Path(out)
        checkpoint.check_writable(self.out)
        self.recording = Recording(recording, lenient=True)
        self.progress = progress
        self.stop_at = stop_at  # recording time at which to stop early (checkpoint kept, resumable)
        # The subsampler (if it needs no features) runs beside the backbone even when torch
        # has every core: it fills the cores the backbone leaves idle between its parallel
        # regions. Measured on 2 cores, 6 alternating runs each: paper-slic 0.93x and
        # offline 0.88x the ms per frame of running it after the backbone (docs/features.md).
        self.pipeline: Pipeline = build_pipeline(config, parallel=True)
        rec = self.recording
        self.learner = Learner(config, rec.robot, rec.cameras, self.pipeline.backbone.dim,
                               self.pipeline.new_score(), self.pipeline.device)
        self.inference_model = copy.deepcopy(self.learner.model).eval()
        self._lane = ThreadPoolExecutor(1, thread_name_prefix="frame", initializer=one_torch_thread)
        self.scheduler = CameraScheduler({name: cam.weight for name, cam in rec.cameras.items()})
        self.state = ReplayState()
        self.framer = FramePoser(lambda cause, message: self.state.skip(cause, message))
        for problem in self.recording.problems:  # rows the lenient reader skipped on open
            text = str(problem)
            cause = ("bad_state_row" if text.startswith(str(self.recording.path / "states.csv"))
                     else "bad_label_row" if text.startswith(str(self.recording.path / "labels")) else "bad_frame_row")
            self.state.skip(cause, text)
        self.labels = any(rec.has_labels(name) for name in rec.cameras)
        self.t0, self.t1 = rec.time_span()
        n = config.runtime.overlays
        self.overlay_times = [self.t0 + (self.t1 - self.t0) * (i + 1) / n for i in range(n)]
        self._last_checkpoint = time.monotonic()

    # --- resume ---------------------------------------------------------------------------

    @classmethod
    def resume(cls, out: str | Path, *, progress: bool = True, stop_at: float | None = None) -> Replay:
        path = Path(out) / CHECKPOINT
        saved = checkpoint.load(path, "wvn-mission")
        from ..plugin.registry import get_registry

        broken = (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError)
        try:
            config = validate(saved["config"], f"config saved in {path}", get_registry())
            replay = cls(config, saved["recording"], out, progress=progress, stop_at=stop_at)
        except broken as exc:
            raise _not_a_mission(path, exc) from None
        try:
            if saved["replay"]["finished"]:
                raise CheckpointError(f"the run in '{out}' already finished; start a new one with another --out")
            replay.learner.load_state_dict(saved["learner"])
            replay.inference_model.load_state_dict(saved["inference_model"])
            replay.scheduler.load_state_dict(saved["scheduler"])
            replay.framer.load_state_dict(saved["frames"])
            replay.pipeline.subsampler.load_state_dict(saved["subsampler"])
            replay.state = ReplayState.from_state(saved["replay"])
        except (CheckpointError, *broken) as exc:
            replay.pipeline.close()
            if isinstance(exc, CheckpointError):
                raise
            raise _not_a_mission(path, exc) from None
        return replay

    def save_checkpoint(self) -> None:
        payload = {
            "config": self.config.model_dump(),
            "recording": str(self.recording.path.resolve()),
            "learner": self.learner.state_dict(),
            "inference_model": self.inference_model.state_dict(),
            "scheduler": self.scheduler.state_dict(),  # with the frames waiting their turn
            "frames": self.framer.state_dict(),  # the frames waiting for odometry
            "subsampler": self.pipeline.subsampler.state_dict(),
            "replay": self.state.to_state(),
        }
        checkpoint.save_atomic(payload, self.out / CHECKPOINT, "wvn-mission")
        self._last_checkpoint = time.monotonic()

    # --- the loop ---------------------------------------------------------------------------

    def run(self) -> dict:
        st, cfg = self.state, self.config
        started = time.monotonic()
        wall_before = st.wall_s
        bar = tqdm(total=round(self.t1 - self.t0, 1), unit="s", desc="replay", disable=not self.progress,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s of recording "
                              "[{elapsed}<{remaining}{postfix}]", leave=False)
        interrupted, stopped = False, None
        try:
            with _stop_between_events() as stop:
                events = self.recording.events(on_error=self._on_recording_error, start=st.events_done)
                for event in events:
                    if stop.requested or (self.stop_at is not None and event.t > self.stop_at):
                        interrupted = True
                        break
                    self._handle(event)
                    st.events_done += 1
                    self._tick(event.t)
                    if bar.total and st.clock is not None:
                        bar.n = round(min(st.clock - self.t0, bar.total), 1)
                        bar.set_postfix_str(self._postfix(), refresh=False)
                        bar.refresh() if st.events_done % 50 == 0 else None
                    if time.monotonic() - self._last_checkpoint > cfg.runtime.checkpoint_period:
                        st.wall_s = wall_before + time.monotonic() - started
                        self._periodic_checkpoint()
                else:
                    self._drain()
                    self.learner.finish()
                    st.finished = True
        except KeyboardInterrupt:
            interrupted = True
        except PluginError as exc:  # runtime.on_plugin_error: stop, or too many failures in a row
            interrupted, stopped = True, exc
        finally:
            bar.close()
            st.wall_s = wall_before + time.monotonic() - started
            self._lane.shutdown()
            self.pipeline.close()
        # outputs first: killed in between, the last periodic checkpoint (not finished) resumes and rewrites them
        metrics = self.write_outputs()
        self.save_checkpoint()
        metrics["interrupted"] = interrupted
        if stopped is not None:
            raise stopped
        return metrics

    def _periodic_checkpoint(self) -> None:
        """A checkpoint during the run; when it cannot be written (disk full) the run stops, the last one kept."""
        try:
            self.save_checkpoint()
        except CheckpointError as exc:
            kept = (self.out / CHECKPOINT).is_file()
            raise CheckpointError(
                f"{exc}. The run stopped at t = {self.state.clock} s of the recording"
                + (f"; make room, then continue it with: wvn run --resume {self.out}" if kept
                   else "; no checkpoint was written yet: make room and start it again")) from exc

    def _handle(self, event) -> None:
        st = self.state
        if isinstance(event, RobotState):
            last = self.learner.last_state_t
            if last is not None and event.t < last:  # e.g. a clock reset: the score needs time order
                st.skip("state_time_backwards", f"{self.recording.path / 'states.csv'}: state at t = {event.t} s "
                                                f"is before the previous state at t = {last} s; skipped")
                return
            try:
                self.learner.add_state(event)
                st.consecutive_state_errors = 0
            except Exception as exc:  # the score plugin (named by the learner) failed on this state
                self._plugin_failed(event, exc)
            posed = self.framer.add_state(event)
        else:
            st.frames_seen += 1
            posed = self.framer.add_frame(event)
        for frame in posed:
            self.scheduler.offer(frame)

    def _tick(self, t: float) -> None:
        """Advance the simulated clock: frames due, training steps due, weight hand-over, curves."""
        st, cfg = self.state, self.config
        rate = cfg.runtime.max_frame_rate
        while True:
            if rate is not None:
                if st.next_frame_slot is not None and t < st.next_frame_slot:
                    break
            frame = self.scheduler.next()
            if frame is None:
                break
            self._process(frame)
            if rate is not None:
                st.next_frame_slot = max(st.next_frame_slot or t, t) + 1.0 / rate
        st.clock = t  # after the frames: they train up to the previous tick, before their nodes
        next_step = self.learner.next_step
        if next_step is None or t - next_step >= TRAINING_LAG:  # no frame came to train beside
            self._train()
        if st.next_sync is None or t >= st.next_sync:
            self._train()  # the weights handed over hold every step due by now
            self.inference_model.load_state_dict(self.learner.model.state_dict())
            st.next_sync = t + cfg.runtime.weight_sync_period
        if st.next_mission_sample is None or t >= st.next_mission_sample:
            self.learner.release_memory()  # once a second of recording
            mission = self.learner.mission
            st.mission_curve["t"].append(t)
            st.mission_curve["nodes"].append(len(mission))
            st.mission_curve["valid_nodes"].append(len(mission.valid_ids))
            st.next_mission_sample = t + 1.0

    def _train(self) -> None:
        """The training steps due by the clock (the last tick whose frames are done)."""
        st = self.state
        if st.clock is None:
            return
        begin = time.perf_counter()
        # A step's small matrix products run faster on one thread than on two whose
        # OpenMP workers sleep between regions (OMP_WAIT_POLICY=PASSIVE): 6.9 vs 10.3 ms.
        with torch_threads(1):
            for result in self.learner.train_until(st.clock):
                problems = self.pipeline.registry.notify("on_training_step", event=TrainingStepEvent(
                    step=result.step, t=result.t, threshold=result.threshold,
                    losses={"total": result.loss_total, "trav": result.loss_trav, "reco": result.loss_reco}))
                self._observer_problems(problems)
                st.timings["training_step"].append((time.perf_counter() - begin) * 1000)
                begin = time.perf_counter()

    def _drain(self) -> None:
        """End of the recording: frames still waiting for odometry get what there is."""
        for frame in self.framer.flush():
            self.scheduler.offer(frame)
        while (frame := self.scheduler.next()) is not None:
            self._process(frame)
        self._train()

    def _process(self, frame: Frame) -> None:
        st, cfg = self.state, self.config
        extractor = self.pipeline.extractor
        try:
            begun = extractor.begin(frame.image, frame.source)
        except Exception as exc:  # WvnError: a bad frame; anything else: a plugin's own bug on it
            self._plugin_failed(frame, exc)
            return
        # The backbone had every core; the rest of the frame (the subsampler still running,
        # pooling) needs one, so the training steps due so far run on the other meanwhile
        # (they come before this frame's node in the mission either way).
        rest = self._lane.submit(extractor.finish, begun)
        try:
            self._train()
        finally:
            wait([rest])
        try:
            extraction = rest.result()
            added = self.learner.add_frame(frame.t, frame.camera, frame.T_world_base, extraction.image,
                                           extraction.segments)
            prediction = None
            if st.frames_processed % cfg.runtime.infer_every == 0:
                begin = time.perf_counter()
                prediction = self.pipeline.predict(self.inference_model, extraction, frame.image.shape[:2])
                st.timings["inference"].append((time.perf_counter() - begin) * 1000)
        except Exception as exc:  # WvnError: a bad frame; anything else: a plugin's own bug on it
            self._plugin_failed(frame, exc)
            return
        st.consecutive_errors = 0
        st.frames_processed += 1
        st.frames_added += added
        for stage, ms in extraction.timings_ms.items():
            st.timings[stage].append(ms)
        if prediction is not None:
            st.frames_inferred += 1
            self._evaluate(frame, prediction)
        self._observer_problems(self.pipeline.registry.notify("on_frame_processed", event=FrameEvent(
            frame=frame, segments=extraction.segments.count, prediction=prediction, added_to_mission=added,
            timings_ms=dict(extraction.timings_ms))))

    def _evaluate(self, frame: Frame, prediction) -> None:
        st = self.state
        threshold = float(self.inference_model.threshold)
        overlay_due = st.overlays_done < len(self.overlay_times) and frame.t >= self.overlay_times[st.overlays_done]
        evaluation_due = st.next_evaluation is None or frame.t >= st.next_evaluation
        label = None
        if self.labels and (evaluation_due or overlay_due):
            try:
                label = self.recording.label_for(frame.camera, frame.t)
            except RecordingError as exc:  # the frame was used; only its evaluation is lost
                st.skip("corrupt_label", str(exc))
        if label is not None and evaluation_due:
            st.next_evaluation = frame.t + self.config.runtime.eval_period
            scores = score_frame(prediction.traversability, label, threshold)
            if scores["auroc"] is not None:
                st.evaluation["t"].append(frame.t)
                st.evaluation["auroc"].append(scores["auroc"])
                st.evaluation["accuracy"].append(scores["accuracy"])
        if overlay_due:
            folder = self.out / "overlays"
            folder.mkdir(exist_ok=True)
            report.save_overlay(folder / f"overlay_{st.overlays_done:02d}_{frame.camera}_{frame.t:08.2f}s.png",
                                frame.image, prediction.traversability, prediction.confidence, threshold,
                                title=f"{frame.camera}, t = {frame.t:.1f} s, {self.learner.trainer.steps} steps",
                                label=label)
            st.overlays_done += 1

    def _plugin_failed(self, item: Frame | RobotState, exc: BaseException) -> None:
        st = self.state
        cause = "plugin_error" if isinstance(exc, PluginError) or not isinstance(exc, WvnError) else "bad_frame"
        where = (f"{item.source or item.camera}" if isinstance(item, Frame)
                 else f"state of {self.recording.path / 'states.csv'}")
        message = f"{where} at t = {item.t} s: {type(exc).__name__}: {exc}"
        st.skip(cause, message)
        counter = "consecutive_errors" if isinstance(item, Frame) else "consecutive_state_errors"
        setattr(st, counter, getattr(st, counter) + 1)
        in_a_row = getattr(st, counter)
        if self.config.runtime.on_plugin_error == "stop" or in_a_row >= MAX_CONSECUTIVE_PLUGIN_ERRORS:
            why = ("runtime.on_plugin_error is 'stop'" if self.config.runtime.on_plugin_error == "stop"
                   else f"{in_a_row} {'frames' if isinstance(item, Frame) else 'states'} in a row failed")
            raise PluginError(f"stopping the run ({why}); what was learned is in '{self.out}' (fix the cause, "
                              f"then continue with: wvn run --resume {self.out}). Last failure: {message}") from exc

    def _on_recording_error(self, error: RecordingError) -> None:
        text = str(error)
        cause = "bad_state" if "states.csv" in text else "corrupt_image"
        self.state.skip(cause, text)

    def _observer_problems(self, problems: list[str]) -> None:
        for problem in problems:
            self.state.skip("observer_error", problem)

    def _postfix(self) -> str:
        mission = self.learner.mission
        curves = self.learner.curves
        loss = f", loss {curves['loss_total'][-1]:.3g}" if curves.get("loss_total") else ""
        return f"{len(mission)} nodes, {len(mission.valid_ids)} valid, {self.learner.trainer.steps} steps{loss}"

    # --- outputs ----------------------------------------------------------------------------

    def write_outputs(self) -> dict:
        metrics = self.metrics()
        model = self.learner.model
        save_model(self.out / MODEL, self.config, model, self.learner.trainer.steps,
                   str(self.recording.path.resolve()))
        checkpoint.write_text_atomic(self.out / "metrics.json", json.dumps(metrics, indent=1))
        try:
            report.save_learning_curves(self.out / "learning_curves.png", metrics)
        except OSError as exc:
            raise CheckpointError(f"cannot write '{self.out / 'learning_curves.png'}': {exc.strerror or exc}; "
                                  f"{self.out / MODEL} and metrics.json are written") from exc
        self.pipeline.registry.notify("on_run_finished", summary=RunSummary(out_dir=str(self.out), metrics=metrics))
        return metrics

    def metrics(self) -> dict:
        st, learner = self.state, self.learner
        curves = {k: list(v) for k, v in learner.curves.items()}
        skipped = Counter(st.skipped)
        skipped.update(learner.skipped)
        for cause, n in getattr(learner.score, "skipped", {}).items():
            if n:
                skipped[f"score_{cause}"] += n
        mission = learner.mission
        frames_per_s = st.frames_processed / st.wall_s if st.wall_s > 0 else None
        ev = dict(st.evaluation)
        last = {k: statistics.fmean(v[-10:]) for k, v in ev.items() if k != "t" and v}
        return {
            "recording": str(self.recording.path.resolve()),
            "config": self.config.model_dump(),
            "frames": {"seen": st.frames_seen, "processed": st.frames_processed, "inferred": st.frames_inferred,
                       "added_to_mission": st.frames_added, "superseded": self.scheduler.superseded},
            "skipped": dict(skipped),
            "skip_details": {k: list(v) for k, v in st.details.items()},
            "mission": {"nodes": len(mission), "valid_nodes": len(mission.valid_ids), "curve": dict(st.mission_curve)},
            "training": {**curves, "steps": learner.trainer.steps, "threshold_kept": learner.threshold_kept},
            "threshold": float(learner.model.threshold),
            "evaluation": {**ev, "last10": last} if ev else {},
            "timings_ms": {stage: _stats(values) for stage, values in st.timings.items()},
            "throughput": {"wall_s": st.wall_s, "frames_per_s": frames_per_s,
                           "recording_s": (st.clock - self.t0) if st.clock is not None else 0.0},
            "finished": st.finished,
        }


def _not_a_mission(path: Path, exc: BaseException) -> CheckpointError:
    return CheckpointError(f"checkpoint '{path}' does not hold a complete mission of this wvn version "
                           f"({type(exc).__name__}: {exc}); start the run again with another --out")


def run_replay(config: Config, recording, out, *, progress: bool = True, stop_at: float | None = None) -> dict:
    return Replay(config, recording, out, progress=progress, stop_at=stop_at).run()


def resume_replay(out, *, progress: bool = True, stop_at: float | None = None) -> dict:
    return Replay.resume(out, progress=progress, stop_at=stop_at).run()


def summary(metrics: dict, out: Path) -> str:
    """The few lines printed at the end of a run."""
    f, m, tr = metrics["frames"], metrics["mission"], metrics["training"]
    skipped = metrics["skipped"]
    lines = [f"{'interrupted' if metrics.get('interrupted') else 'finished'}: {f['seen']} frames seen, "
             f"{f['processed']} processed, {f['inferred']} inferred"
             + (f"; skipped {', '.join(f'{n} {k}' for k, n in sorted(skipped.items()))}" if skipped else "")]
    lines.append(f"mission: {m['nodes']} nodes, {m['valid_nodes']} valid; {tr['steps']} training steps; "
                 f"threshold {metrics['threshold']:.3f}"
                 + (f" (kept on {tr['threshold_kept']} one-class batches)" if tr.get("threshold_kept") else ""))
    if tr.get("loss_total"):
        tail = slice(-50, None)
        lines.append("loss (mean of last 50 steps): " + ", ".join(
            f"{k.removeprefix('loss_')} {statistics.fmean(tr[k][tail]):.4g}" for k in ("loss_total", "loss_trav", "loss_reco")))
    if metrics["evaluation"]:
        last = metrics["evaluation"]["last10"]
        lines.append(f"against labels (last 10 labelled frames): AUROC {last['auroc']:.3f}, "
                     f"accuracy at threshold {last['accuracy']:.3f}")
    t = metrics["timings_ms"]
    stages = ", ".join(f"{k} {t[k]['median']:.1f}" for k in ("backbone", "subsampler", "pooling", "inference",
                                                            "training_step") if k in t)
    fps = metrics["throughput"]["frames_per_s"]
    lines.append(f"speed: {fps:.2f} frames/s over {metrics['throughput']['wall_s']:.1f} s; median ms: {stages}"
                 if fps else "speed: no frame processed")
    lines.append(f"wrote: {out / MODEL}, {out / 'metrics.json'}, {out / 'learning_curves.png'}"
                 + (f", {out / 'overlays'}/" if (out / "overlays").is_dir() else ""))
    if not metrics["finished"]:
        lines.append(f"resume with: wvn run --resume {out}")
    return "\n".join(lines)


def _stats(values: list[float]) -> dict:
    if not values:
        return {}
    a = np.asarray(values)
    return {"median": float(np.median(a)), "mean": float(a.mean()), "p90": float(np.percentile(a, 90)),
            "count": len(a)}


class _StopRequest:
    requested = False


@contextmanager
def _stop_between_events():
    """SIGINT and SIGTERM ask the loop to stop after the event in hand, so the checkpoint
    holds whole events and a resumed run continues exactly; a second signal interrupts at once."""
    stop = _StopRequest()

    def handler(signum, frame):
        if stop.requested:
            raise KeyboardInterrupt
        stop.requested = True

    try:
        previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread: leave signals alone
        yield stop
        return
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
