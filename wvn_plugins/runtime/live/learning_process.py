"""The learning process of the live runtime (paper Fig. 2, right): a child started with 'spawn'.

It runs the `Learner` (score, supervision and mission graphs, trainer) at
`learning.train_rate` steps per wall-clock second on what the feature process sends
(`messages`), hands weights back every `weight_sync_period` seconds and forwards each
step. Asked to stop (or on SIGTERM) it flushes the score, writes ``model.pt`` and
reports. When the feature process dies it notices within POLL, writes ``model.pt`` and
``metrics.json`` itself, says so on stderr and exits with status 1.
"""

from __future__ import annotations

import dataclasses
import multiprocessing as mp
import os
import queue
import signal
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from ...config import Config
from ...core import checkpoint
from ...core.errors import WvnError
from ...core.files import MODEL
from ...core.geometry import Pose
from ...core.types import MissionEvent, Segments
from ...learning.learner import Learner
from ...learning.model_file import save_model
from ...pipeline.build import construct, resolve_device
from ...report import metrics as schema
from ..run import Ledger, RunOutputs, learner_skips, training_section
from . import messages as msg

CHECKPOINT = "wvn-live-learner"  # the kind of the files `msg.Save(checkpoint=True)` writes
POLL = 0.05  # s: the longest either process blocks without checking on the other
STOP_TIMEOUT = 60.0  # s for the messages of the last words to find room


def main(config: Config, score_info, robot, cameras, dim: int, out: str, source: str, threads: int,
         observed: bool, inbox, outbox) -> None:
    """Entry point of the spawned learning process. `observed`: the feature process has observers, so the
    mission is sent to it once a second (`msg.MissionUpdate`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the feature process decides
    stop_signal: list[str] = []
    signal.signal(signal.SIGTERM, lambda signum, frame: stop_signal.append("SIGTERM"))
    torch.set_num_threads(threads)
    try:
        device = resolve_device(config.runtime.device)
        learner = Learner(config, robot, cameras, dim, construct(score_info, config, device), device)
        outbox.put(msg.Ready(os.getpid(), msg.arrays(learner.model.state_dict())))
        code = LearnerLoop(config, learner, Path(out), source, threads, inbox, outbox, stop_signal, observed).run()
    except BaseException as exc:
        outbox.put(msg.Failed(f"{type(exc).__name__}: {exc}", traceback.format_exc()))
        outbox.close()
        parent = mp.parent_process()
        if parent is not None and parent.is_alive():
            outbox.join_thread()  # the message must reach the pipe before this process ends
        else:
            outbox.cancel_join_thread()  # nobody would read it: never block on exit
        sys.exit(1)
    sys.exit(code)


class LearnerLoop:
    def __init__(self, config: Config, learner: Learner, out: Path, source: str, threads: int, inbox, outbox,
                 stop_signal: list[str], observed: bool = False):
        self.config, self.learner, self.out, self.source = config, learner, out, source
        self.observed = observed
        self.unsent: MissionEvent | None = None  # a mission update the outbox had no room for
        self.threads, self.inbox, self.outbox, self.stop_signal = threads, inbox, outbox, stop_signal
        self.parent = mp.parent_process()
        self.started = time.monotonic()
        self.counts: Counter[str] = Counter()
        self.ledger = Ledger()
        self.step_t: list[float] = []  # each step's time on the source's clock
        self.steps_out: list = []  # training steps not yet forwarded
        self.paused = False  # asked to take no training steps (msg.Pause)

    def now(self) -> float:
        return time.monotonic() - self.started

    def run(self) -> int:
        period = self.config.runtime.weight_sync_period
        next_sync = 0.0
        synced_steps = 0
        learner, step_period = self.learner, 1.0 / self.config.learning.train_rate
        while True:
            if self.parent is None or not self.parent.is_alive():
                return self._orphaned()
            if self.stop_signal:
                self._finish(self.stop_signal[0])
                return 0
            now = self.now()
            due = now + POLL if self.paused else learner.next_step if learner.next_step is not None else now
            try:
                message = self.inbox.get(timeout=min(POLL, max(0.0, due - now))) if due > now \
                    else self.inbox.get_nowait()
            except queue.Empty:
                message = None
            while message is not None:
                if isinstance(message, msg.Stop):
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
            for result in [] if self.paused else learner.train_until(now):
                self.ledger.timings["training_step"].append((time.perf_counter() - begin) * 1000)
                stream_t = learner.last_state_t if learner.last_state_t is not None else result.t
                self.step_t.append(stream_t)
                self.steps_out.append(dataclasses.replace(result, t=stream_t))
                begin = time.perf_counter()
            if self.steps_out and self._offer(msg.Steps(self.steps_out)):
                self.steps_out = []
            if now >= next_sync:
                steps = learner.trainer.steps
                if steps > synced_steps and self._offer(msg.Weights(steps, msg.arrays(learner.model.state_dict()))):
                    synced_steps = steps
                    self.counts["syncs_sent"] += 1
                next_sync = now + period
            mission = self.ledger.sample_mission(learner.last_state_t, learner, observed=self.observed)
            if mission is not None:
                if self.unsent is not None:  # the last one found no room: its footprints go with this one
                    mission = dataclasses.replace(
                        mission, footprints=np.concatenate([self.unsent.footprints, mission.footprints]),
                        footprint_tau=np.concatenate([self.unsent.footprint_tau, mission.footprint_tau]))
                self.unsent = None if self._offer(msg.MissionUpdate(mission)) else mission

    def _handle(self, message: msg.ToLearner) -> None:
        if isinstance(message, msg.States):
            for state in message.states:
                if self.ledger.admit(state, self.learner.last_state_t, f"source {self.source}"):
                    self.learner.add_state(state)
            self.counts["states"] += len(message.states)
            return
        if isinstance(message, msg.Save):
            self._save(message.path, message.checkpoint)
            return
        if isinstance(message, msg.Pause):
            self.paused = message.paused
            if self.paused:
                self.learner.next_step = None  # on resume, training starts afresh: no steps missed while paused
            return
        assert isinstance(message, msg.ExtractedFrame)
        segments = Segments(map=torch.from_numpy(message.segment_map), embeddings=torch.from_numpy(message.embeddings))
        self.counts["frames"] += 1
        self.counts["frames_added"] += self.learner.add_frame(message.t, message.camera, Pose(message.T_world_base),
                                                              message.image, segments)

    def _save(self, path: str, whole: bool = False) -> None:
        """Write the model (or, `whole`, the learner's state) as it is now; a failure is answered, not raised:
        the learner goes on."""
        steps, error = self.learner.trainer.steps, None
        try:
            if whole:
                checkpoint.save_atomic({"config": self.config.model_dump(), "source": self.source, "steps": steps,
                                        "learner": self.learner.state_dict()}, Path(path), CHECKPOINT)
            else:
                save_model(path, self.config, self.learner.model, steps, self.source)
        except (WvnError, OSError) as exc:
            error = f"{type(exc).__name__}: {exc}"
        self.outbox.put(msg.Saved(path, steps, error), timeout=STOP_TIMEOUT)

    def _offer(self, message: msg.Steps | msg.Weights | msg.MissionUpdate) -> bool:
        try:
            self.outbox.put_nowait(message)
            return True
        except queue.Full:  # the feature process is busy with a frame: try again later
            self.counts[f"{type(message).__name__.lower()}_deferred"] += 1
            return False

    def _finish(self, stopped_by: str) -> None:
        self.learner.finish()
        save_model(self.out / MODEL, self.config, self.learner.model, self.learner.trainer.steps, self.source)
        if self.steps_out:
            self.outbox.put(msg.Steps(self.steps_out), timeout=STOP_TIMEOUT)
        self.outbox.put(msg.Done(self.report(stopped_by)), timeout=STOP_TIMEOUT)

    def _orphaned(self) -> int:
        """The feature process is gone: keep what was learned, say so, stop."""
        self.outbox.cancel_join_thread()  # nobody reads it any more: never block on exit
        parent = self.parent.pid if self.parent is not None else "?"
        error = f"the feature process (pid {parent}) is gone (killed or crashed)"
        try:
            self.learner.finish()
            outputs = RunOutputs(self.out, claimed=True)
            save_model(outputs.model, self.config, self.learner.model, self.learner.trainer.steps, self.source)
            report = self.report("error")
            outputs.write_metrics(schema.RunMetrics(
                **schema.header(), runtime="live", source=self.source, config=self.config.model_dump(),
                finished=False, interrupted=False, stopped_by="error", error=f"LiveError: {error}", frames=None,
                states=report.states, skipped=report.skipped, skip_details=report.skip_details,
                mission=report.mission, training=report.training, threshold=report.threshold,
                timings_ms=report.timings_ms,
                throughput=schema.Throughput(wall_s=report.wall_s, frames_per_s=None,
                                             training_steps_per_s=report.steps_per_s),
                processes={"learner": schema.Process(pid=report.pid, threads=report.threads)}))
            kept = f"the learning process (pid {os.getpid()}) wrote {outputs.model} " \
                   f"({self.learner.trainer.steps} training steps) and stops"
        except (WvnError, OSError, RuntimeError) as exc:  # the last thing it does: say what went wrong
            kept = f"the learning process (pid {os.getpid()}) could not save its model: {type(exc).__name__}: {exc}"
        print(f"wvn live: error: {error}; {kept}", file=sys.stderr, flush=True)
        return 1

    def report(self, stopped_by: str) -> msg.LearnerReport:
        learner, wall = self.learner, self.now()
        mission = learner.mission
        skipped = self.ledger.skipped + learner_skips(learner)
        if self.counts["steps_missed"]:
            skipped["training_steps_missed"] = self.counts["steps_missed"]
        wall_times = learner.curves.get("t", [])  # the learner's own clock: wall seconds
        return msg.LearnerReport(
            pid=os.getpid(), threads=self.threads, wall_s=wall, states=self.counts["states"],
            frames=self.counts["frames"], frames_added=self.counts["frames_added"],
            mission=schema.Mission(nodes=len(mission), valid_nodes=len(mission.valid_ids),
                                   nodes_per_camera=dict(Counter(node.camera for node in mission.nodes)),
                                   curve=schema.MissionCurve(**self.ledger.mission_curve)),
            training=training_section(learner, t=list(self.step_t), syncs_sent=self.counts["syncs_sent"]),
            threshold=float(learner.model.threshold),
            steps_per_s=(len(wall_times) - 1) / (wall_times[-1] - wall_times[0]) if len(wall_times) > 2 else None,
            timings_ms=self.ledger.timing_stats(), skipped=dict(skipped), skip_details=self.ledger.details_dict(),
            stopped_by=stopped_by)
