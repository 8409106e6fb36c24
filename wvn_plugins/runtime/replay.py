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
import statistics
import sys
import time
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from ..config import Config, validate
from ..core import checkpoint
from ..core.errors import CheckpointError, ConfigError, PluginError, RecordingError
from ..core.files import CHECKPOINT, OVERLAYS
from ..core.threads import one_torch_thread, torch_threads
from ..core.types import Features, Frame, FrameEvent, RobotState, RunStartedEvent
from ..data.recording import Recording
from ..learning.learner import Learner
from ..learning.model_file import save_model
from ..pipeline.build import Pipeline, build_observers, build_pipeline
from ..core.cache import FeatureCache
from ..plugin.boundary import check_state, guarded, plugin_label
from ..report import metrics as schema
from ..report import plots as report
from ..report.evaluate import score_frame
from .run import Ledger, RunOutputs, StopSignals, failure_message, learner_skips, step_event, training_section
from .scheduler import CameraScheduler, FramePoser

TRAINING_LAG = 0.5  # s of recording: training steps wait at most this long for a frame to run beside
_LEDGER_KEYS = ("skipped", "details", "timings", "mission_curve")


@dataclass
class ReplayState:
    """Everything of a replay besides the learner's own state: all of it goes into checkpoints."""

    events_done: int = 0
    clock: float | None = None
    next_sync: float | None = None
    next_frame_slot: float | None = None  # with runtime.max_frame_rate
    next_evaluation: float | None = None
    frames_seen: int = 0
    frames_processed: int = 0
    frames_inferred: int = 0
    frames_added: int = 0
    evaluation: dict = field(default_factory=lambda: {"t": [], "auroc": [], "accuracy": []})
    overlays_done: int = 0
    wall_s: float = 0.0
    finished: bool = False
    ledger: Ledger = field(default_factory=Ledger)

    def to_state(self) -> dict:
        """Plain data, in the layout of wvn 0.1.0's checkpoints (which therefore still resume)."""
        state = {k: getattr(self, k) for k in self.__dataclass_fields__ if k != "ledger"}
        ledger = self.ledger
        state.update({"consecutive_errors": ledger.in_a_row["frames"],
                      "consecutive_state_errors": ledger.in_a_row["states"],
                      "next_mission_sample": ledger.next_mission_sample})
        for key in _LEDGER_KEYS:
            state[key] = {k: (list(v) if isinstance(v, list) else v) for k, v in getattr(ledger, key).items()}
        state["evaluation"] = {k: list(v) for k, v in self.evaluation.items()}
        return state

    @classmethod
    def from_state(cls, state: dict) -> ReplayState:
        ledger_only = {*_LEDGER_KEYS, "consecutive_errors", "consecutive_state_errors", "next_mission_sample"}
        out = cls(**{k: v for k, v in state.items() if k not in ledger_only and k != "evaluation"})
        out.evaluation = {key: list(state["evaluation"].get(key, [])) for key in ("t", "auroc", "accuracy")}
        ledger = out.ledger
        ledger.skipped.update(state["skipped"])
        for key in ("details", "timings", "mission_curve"):
            getattr(ledger, key).update({k: list(v) for k, v in state[key].items()})
        ledger.in_a_row.update(frames=state["consecutive_errors"], states=state["consecutive_state_errors"])
        ledger.next_mission_sample = state["next_mission_sample"]
        return out


class Replay:
    def __init__(self, config: Config, recording: str | Path, out: str | Path, *, progress: bool = True,
                 stop_at: float | None = None, overwrite: bool = False, keep: tuple[str, ...] = (),
                 claimed: bool = False, feature_cache: FeatureCache | None = None):
        if stop_at is not None and not stop_at >= 0:
            raise ConfigError(f"--stop-at {stop_at}: expected seconds since the recording's first stamp, >= 0")
        self.config = config
        self.cache = feature_cache
        # features computed ahead in a batch (runtime.backbone_batch), by (camera, t): with their ms share
        self._ahead: dict[tuple[str, float], tuple[Features, float]] = {}
        self._coming: Future | None = None  # the next batch, on the backbone lane
        self.outputs = RunOutputs(out, overwrite=overwrite, keep=keep, claimed=claimed)
        self.out = self.outputs.path
        try:
            self._set_up(recording, progress, stop_at)
        except BaseException:
            self.outputs.abandon()  # a run that cannot start leaves no empty folder behind
            raise

    def _set_up(self, recording: str | Path, progress: bool, stop_at: float | None) -> None:
        config = self.config
        self.recording = Recording(recording, lenient=True)
        self.progress = progress
        self.stop_at = stop_at  # s since the recording's first stamp: stop early there (checkpoint kept, resumable)
        # The subsampler (if it needs no features) runs beside the backbone even when torch
        # has every core: it fills the cores the backbone leaves idle between its parallel
        # regions (docs/features.md has the measurement).
        self.pipeline: Pipeline = build_pipeline(config, parallel=True, cache=self.cache)
        self.observers = build_observers(config, self.pipeline.registry)
        self.resumed = False  # continued from a checkpoint (`resume`): observers are told so
        rec = self.recording
        self.learner = Learner(config, rec.robot, rec.cameras, self.pipeline.backbone.dim,
                               self.pipeline.new_score(), self.pipeline.device)
        self.inference_model = copy.deepcopy(self.learner.model).eval()
        self._lane = ThreadPoolExecutor(1, thread_name_prefix="frame", initializer=one_torch_thread)
        # the batched backbone's thread (runtime.backbone_batch): it runs beside the frames' own work, which
        # keeps one core busy, so one torch thread fewer than here
        threads = max(1, torch.get_num_threads() - 1)
        self._backbone_lane = ThreadPoolExecutor(1, thread_name_prefix="backbone",
                                                 initializer=lambda: torch.set_num_threads(threads))
        self.scheduler = CameraScheduler({name: cam.weight for name, cam in rec.cameras.items()})
        self.state = ReplayState()
        self.framer = FramePoser(lambda cause, message: self.state.ledger.skip(cause, message))
        for problem in self.recording.problems:  # rows the lenient reader skipped on open
            self.state.ledger.recording_problem(problem)
        self.labels = any(rec.has_labels(name) for name in rec.cameras)
        self.t0, self.t1 = rec.time_span()
        n = config.runtime.overlays
        # spread over the recording; none at its very end, where the last stamp may be a state's, not a frame's
        self.overlay_times = [self.t0 + (self.t1 - self.t0) * (i + 0.5) / n for i in range(n)]
        self._last_checkpoint = time.monotonic()

    # --- resume ---------------------------------------------------------------------------

    @classmethod
    def resume(cls, out: str | Path, *, progress: bool = True, stop_at: float | None = None,
               feature_cache: FeatureCache | None = None, recording: str | Path | None = None) -> Replay:
        """`recording`: where the checkpoint's recording is on this machine, if not where it was (a copy shipped
        to a cluster node)."""
        path = Path(out) / CHECKPOINT
        saved = checkpoint.load(path, "wvn-mission")
        from ..plugin.registry import get_registry

        broken = (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError)
        try:
            config = validate(saved["config"], f"config saved in {path}", get_registry())
            replay = cls(config, recording or saved["recording"], out, progress=progress, stop_at=stop_at, claimed=True,
                         feature_cache=feature_cache)
        except broken as exc:
            raise _not_a_mission(path, exc) from None
        try:
            if saved["replay"]["finished"]:
                raise CheckpointError(f"the run in '{out}' already finished; start a new one with another --out")
            replay.pipeline.check_feature_size(saved["learner"]["trainer"]["model_config"]["dim"], f"checkpoint '{path}'")
            replay.learner.load_state_dict(saved["learner"])
            replay.inference_model.load_state_dict(saved["inference_model"])
            replay.scheduler.load_state_dict(saved["scheduler"])
            replay.framer.load_state_dict(saved["frames"])
            replay.pipeline.subsampler.load_state_dict(saved["subsampler"])
            replay.state = ReplayState.from_state(saved["replay"])
            replay.resumed = True
        except (CheckpointError, *broken) as exc:
            replay.pipeline.close()
            if isinstance(exc, CheckpointError):
                raise
            raise _not_a_mission(path, exc) from None
        return replay

    def save_checkpoint(self) -> None:
        label = plugin_label("subsampler", self.pipeline.subsampler)
        payload = {
            "config": self.config.model_dump(),
            "recording": str(self.recording.path.resolve()),
            "learner": self.learner.state_dict(),
            "inference_model": self.inference_model.state_dict(),
            "scheduler": self.scheduler.state_dict(),  # with the frames waiting their turn
            "frames": self.framer.state_dict(),  # the frames waiting for odometry
            "subsampler": check_state(label, guarded(label, self.pipeline.subsampler.state_dict)()),
            "replay": self.state.to_state(),
        }
        checkpoint.save_atomic(payload, self.outputs.checkpoint, "wvn-mission")
        self._last_checkpoint = time.monotonic()

    # --- the loop ---------------------------------------------------------------------------

    def run(self) -> dict:
        """Replay to the end (or `stop_at`, or a signal); returns what it wrote to metrics.json."""
        st, cfg = self.state, self.config
        started = time.monotonic()
        wall_before = st.wall_s
        bar = tqdm(total=round(self.t1 - self.t0, 1), unit="s", desc="replay", disable=not self.progress,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s of recording "
                              "[{elapsed}<{remaining}{postfix}]", leave=False)
        interrupted, stopped = False, None
        rec = self.recording
        st.ledger.observed(self.observers.notify("on_run_started", event=RunStartedEvent(
            out_dir=str(self.out), resumed=self.resumed, runtime="replay", config=cfg.model_dump(),
            cameras=dict(rec.cameras), robot=rec.robot, t_start=self.t0, labels=self.labels)))
        try:
            with StopSignals() as signals:
                events = self.recording.events(on_error=st.ledger.unreadable, start=st.events_done)
                for event in events:
                    if signals.requested or (self.stop_at is not None and event.t - self.t0 > self.stop_at):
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
            self._backbone_lane.shutdown(cancel_futures=True)
            self.pipeline.close()
            if self.cache is not None and self.progress:
                print(self.cache.summary(), file=sys.stderr, flush=True)
        # outputs first: killed in between, the last periodic checkpoint (not finished) resumes and rewrites them
        metrics = self.write_outputs(interrupted)
        self.save_checkpoint()
        if stopped is not None:
            raise stopped
        return metrics.model_dump()

    def _periodic_checkpoint(self) -> None:
        """A checkpoint during the run; when it cannot be written (disk full) the run stops, the last one kept."""
        try:
            self.save_checkpoint()
        except CheckpointError as exc:
            kept = self.outputs.checkpoint.is_file()
            raise CheckpointError(
                f"{exc}. The run stopped at t = {self.state.clock} s of the recording"
                + (f"; make room, then continue it with: wvn run --resume {self.out}" if kept
                   else "; no checkpoint was written yet: make room and start it again")) from exc

    def _handle(self, event) -> None:
        st = self.state
        if isinstance(event, RobotState):
            if st.ledger.admit(event, self.learner.last_state_t, str(self.recording.path / "states.csv")):
                try:
                    self.learner.add_state(event)
                    st.ledger.succeeded("states")
                except Exception as exc:  # the score plugin (named by the learner) failed on this state
                    self._plugin_failed(event, exc)
                posed = self.framer.add_state(event)
            else:
                return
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
        mission = st.ledger.sample_mission(t, self.learner, observed=self.observers.active)
        if mission is not None:
            st.ledger.observed(self.observers.notify("on_mission_updated", event=mission))

    def _train(self) -> None:
        """The training steps due by the clock (the last tick whose frames are done)."""
        st = self.state
        if st.clock is None:
            return
        begin = time.perf_counter()
        # A step's small matrix products run faster on one thread than on two whose
        # OpenMP workers sleep between regions (OMP_WAIT_POLICY=PASSIVE; docs/learning.md).
        with torch_threads(1):
            for result in self.learner.train_until(st.clock):
                st.ledger.observed(self.observers.notify("on_training_step", event=step_event(result)))
                st.ledger.timings["training_step"].append((time.perf_counter() - begin) * 1000)
                begin = time.perf_counter()

    def _drain(self) -> None:
        """End of the recording: frames still waiting for odometry get what there is."""
        for waiting in self.framer.flush():
            self.scheduler.offer(waiting)
        while (frame := self.scheduler.next()) is not None:
            self._process(frame)
        self._train()

    def _process(self, frame: Frame) -> None:
        st, cfg = self.state, self.config
        extractor = self.pipeline.extractor
        try:
            begun = extractor.begin(frame.image, frame.source, self._features_ahead(frame))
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
            assert frame.T_world_base is not None  # the FramePoser posed it
            added = self.learner.add_frame(frame.t, frame.camera, frame.T_world_base, extraction.image,
                                           extraction.segments)
            prediction = None
            if st.frames_processed % cfg.runtime.infer_every == 0:
                begin = time.perf_counter()
                prediction = self.pipeline.predict(self.inference_model, extraction, frame.image.shape[:2])
                st.ledger.timings["inference"].append((time.perf_counter() - begin) * 1000)
        except Exception as exc:  # WvnError: a bad frame; anything else: a plugin's own bug on it
            self._plugin_failed(frame, exc)
            return
        st.ledger.succeeded("frames")
        st.frames_processed += 1
        st.frames_added += added
        for stage, ms in extraction.timings_ms.items():
            st.ledger.timings[stage].append(ms)
        scores = None
        if prediction is not None:
            st.frames_inferred += 1
            scores = self._evaluate(frame, prediction)
        if self.observers.active:
            st.ledger.observed(self.observers.notify("on_frame_processed", event=FrameEvent(
                frame=frame, segments=extraction.segments.count, prediction=prediction, added_to_mission=added,
                timings_ms=dict(extraction.timings_ms), segment_map=extraction.segments.map.cpu().numpy(),
                threshold=float(self.inference_model.threshold), scores=scores)))

    def _features_ahead(self, frame: Frame) -> tuple[Features, float] | None:
        """This frame's features if a batch made them ahead; else, with runtime.backbone_batch N > 1, those of
        it and the next N - 1 frames in one batch now. Each time a batch is taken up the next N frames go to
        the backbone lane, where their batch runs while these frames are segmented and trained beside (the
        backbone owes nothing to what is learned). A batch that fails leaves each of its frames to its own
        extraction, where the failure is the frame's."""
        n = self.config.runtime.backbone_batch
        if n == 1:
            return None
        key = (frame.camera, frame.t)
        if key not in self._ahead and self._coming is not None:  # it may be in the batch on the backbone lane
            self._ahead.update(self._coming.result())
            self._coming = None
        for old in [k for k in self._ahead if k[1] < frame.t]:  # frames the scheduler superseded
            del self._ahead[old]
        if key not in self._ahead:
            upcoming = [f for f in self.recording.frames_after(frame.t, n - 1) if (f.camera, f.t) not in self._ahead]
            self._ahead.update(self._batch([frame, *upcoming]))
        ahead = self._ahead.pop(key, None)
        if self._coming is None and ahead is not None:
            last = max([t for _, t in self._ahead] + [frame.t])
            self._coming = self._backbone_lane.submit(lambda: self._batch(self.recording.frames_after(last, n)))
        return ahead

    def _batch(self, frames: list[Frame]) -> dict[tuple[str, float], tuple[Features, float]]:
        """The features of `frames` by (camera, t), with each one's share of the batch's milliseconds; none
        when the batch fails."""
        if not frames:
            return {}
        extractor = self.pipeline.extractor
        try:
            begin = time.perf_counter()
            features = extractor.backbone_features([extractor.resized(f.image, f.source)[0] for f in frames])
        except Exception:  # noqa: BLE001  (the frame that breaks it fails alone, in its own extraction)
            return {}
        share = (time.perf_counter() - begin) * 1000 / len(frames)
        return {(f.camera, f.t): (feats, share) for f, feats in zip(frames, features)}

    def _evaluate(self, frame: Frame, prediction) -> dict[str, float] | None:
        """Scores the frame against its label when one is due (returned, for observers); writes an overlay when
        one is due."""
        st = self.state
        threshold = float(self.inference_model.threshold)
        overlay_due = st.overlays_done < len(self.overlay_times) and frame.t >= self.overlay_times[st.overlays_done]
        evaluation_due = st.next_evaluation is None or frame.t >= st.next_evaluation
        label = None
        if self.labels and (evaluation_due or overlay_due):
            try:
                label = self.recording.label_for(frame.camera, frame.t)
            except RecordingError as exc:  # the frame was used; only its evaluation is lost
                st.ledger.skip("corrupt_label", str(exc))
        scored = None
        if label is not None and evaluation_due:
            st.next_evaluation = frame.t + self.config.runtime.eval_period
            scores = score_frame(prediction.traversability, label, threshold)
            if scores["auroc"] is not None:
                st.evaluation["t"].append(frame.t)
                st.evaluation["auroc"].append(scores["auroc"])
                st.evaluation["accuracy"].append(scores["accuracy"])
                scored = {key: float(scores[key]) for key in ("auroc", "accuracy") if scores[key] is not None}
        if overlay_due:
            folder = self.out / OVERLAYS
            folder.mkdir(exist_ok=True)
            since = frame.t - self.t0  # a person reads it: time since the recording's start, not the stamp
            report.save_overlay(folder / f"overlay_{st.overlays_done:02d}_{frame.camera}_{since:08.2f}s.png",
                                frame.image, prediction.traversability, prediction.confidence, threshold,
                                title=f"{frame.camera}, {since:.1f} s into the recording, "
                                      f"{self.learner.trainer.steps} steps",
                                label=label)
            st.overlays_done += 1
        return scored

    def _plugin_failed(self, item: Frame | RobotState, exc: BaseException) -> None:
        where = (f"{item.source or item.camera}" if isinstance(item, Frame)
                 else f"state of {self.recording.path / 'states.csv'}")
        message = failure_message(where, item.t, exc)
        why = self.state.ledger.failed("frames" if isinstance(item, Frame) else "states", message, exc,
                                       self.config.runtime.on_plugin_error)
        if why is not None:
            raise PluginError(f"stopping the run ({why}); what was learned is in '{self.out}' (fix the cause, "
                              f"then continue with: wvn run --resume {self.out}). Last failure: {message}") from exc

    def _postfix(self) -> str:
        mission = self.learner.mission
        curves = self.learner.curves
        loss = f", loss {curves['loss_total'][-1]:.3g}" if curves.get("loss_total") else ""
        return f"{len(mission)} nodes, {len(mission.valid_ids)} valid, {self.learner.trainer.steps} steps{loss}"

    # --- outputs ----------------------------------------------------------------------------

    def write_outputs(self, interrupted: bool = False) -> schema.RunMetrics:
        metrics = self.metrics(interrupted)
        save_model(self.outputs.model, self.config, self.learner.model, self.learner.trainer.steps,
                   str(self.recording.path.resolve()))
        self.outputs.write_metrics(metrics)
        self.outputs.write_report(metrics, self.observers)
        return metrics

    def metrics(self, interrupted: bool = False) -> schema.RunMetrics:
        st, learner = self.state, self.learner
        skipped = st.ledger.skipped + learner_skips(learner)
        mission = learner.mission
        ev = st.evaluation
        evaluation = None
        if ev["t"]:
            last = {k: statistics.fmean(v[-10:]) for k, v in ev.items() if k != "t" and v}
            evaluation = schema.Evaluation(**ev, last10=last)
        return schema.RunMetrics(
            **schema.header(), runtime="replay", source=str(self.recording.path.resolve()), t_start=self.t0,
            config=self.config.model_dump(), finished=st.finished, interrupted=interrupted,
            frames=schema.Frames(seen=st.frames_seen, processed=st.frames_processed, inferred=st.frames_inferred,
                                 added_to_mission=st.frames_added, superseded=self.scheduler.superseded),
            skipped=dict(skipped), skip_details=st.ledger.details_dict(),
            mission=schema.Mission(nodes=len(mission), valid_nodes=len(mission.valid_ids),
                                   curve=schema.MissionCurve(**st.ledger.mission_curve)),
            training=training_section(learner),
            threshold=float(learner.model.threshold),
            evaluation=evaluation,
            timings_ms=st.ledger.timing_stats(),
            throughput=schema.Throughput(
                wall_s=st.wall_s, frames_per_s=st.frames_processed / st.wall_s if st.wall_s > 0 else None,
                recording_s=(st.clock - self.t0) if st.clock is not None else 0.0),
        )


def _not_a_mission(path: Path, exc: BaseException) -> CheckpointError:
    return CheckpointError(f"checkpoint '{path}' does not hold a complete mission of this wvn version "
                           f"({type(exc).__name__}: {exc}); start the run again with another --out")


def run_replay(config: Config, recording, out, *, progress: bool = True, stop_at: float | None = None,
               overwrite: bool = False, keep: tuple[str, ...] = (), feature_cache: FeatureCache | None = None) -> dict:
    """Replay into `out`, a new or empty folder (`overwrite`: an earlier run's is replaced; `keep`: names of the
    caller's own files there, see `run.claim_folder`; `feature_cache`: features read from and stored there)."""
    return Replay(config, recording, out, progress=progress, stop_at=stop_at, overwrite=overwrite, keep=keep,
                  feature_cache=feature_cache).run()


def resume_replay(out, *, progress: bool = True, stop_at: float | None = None,
                  feature_cache: FeatureCache | None = None, recording: str | Path | None = None) -> dict:
    return Replay.resume(out, progress=progress, stop_at=stop_at, feature_cache=feature_cache,
                         recording=recording).run()
