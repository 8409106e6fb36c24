"""The schema of ``metrics.json``, which `wvn run` and `wvn live` write and `wvn study` and `wvn demo` read.

Fields and units: docs/metrics.md. A file carries its `schema_version`; `read_metrics`
upgrades files of version 2 and those of version 1 (written by wvn 0.1.0, without the
field) as far as they go: a replay's (`wvn run`) is upgraded, a live run's is refused
with its version named.
"""

from __future__ import annotations

import datetime
import json
import platform
from pathlib import Path
from typing import Any, Final, Literal

from pydantic import BaseModel, ConfigDict, ValidationError

from ..core.errors import CheckpointError

SCHEMA_VERSION: Final = 3


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TimingStats(_Section):
    """Milliseconds per call of one stage."""

    median: float
    mean: float
    p90: float
    count: int


class Frames(_Section):
    seen: int  # read from the recording, or received from the live source
    processed: int  # through feature extraction without a failure
    inferred: int  # of those, also through inference (runtime.infer_every)
    added_to_mission: int  # became mission nodes
    superseded: int  # replaced by a newer frame of their camera before their turn
    sent_to_learner: int | None = None  # live: handed to the learning process
    per_camera: dict[str, dict[str, int]] | None = None  # live: received, processed, inferred, sent


class MissionCurve(_Section):
    t: list[float] = []  # s, the recording's (source's) clock, once a second
    nodes: list[int] = []
    valid_nodes: list[int] = []


class Mission(_Section):
    nodes: int | None = None  # None: the learning process reported nothing (it died)
    valid_nodes: int | None = None
    nodes_per_camera: dict[str, int] | None = None
    curve: MissionCurve = MissionCurve()


class Training(_Section):
    step: list[int] = []  # one entry per training step in each list
    t: list[float] = []  # s on the recording's (source's) clock, see docs/metrics.md
    loss_total: list[float] = []
    loss_trav: list[float] = []
    loss_reco: list[float] = []
    threshold: list[float] = []
    steps: int = 0
    threshold_unchanged_steps: int = 0  # steps whose batches gave no ROC (one class only): the threshold stayed
    syncs_sent: int | None = None  # live: weight hand-overs the learning process made


class Evaluation(_Section):
    t: list[float]  # s, the recording's clock
    auroc: list[float]
    accuracy: list[float | None]
    last10: dict[str, float]  # mean of the last 10 entries of auroc and accuracy


class Throughput(_Section):
    wall_s: float  # s of wall-clock time the run took (without writing its outputs)
    frames_per_s: float | None  # processed frames per wall second
    recording_s: float | None = None  # replay: seconds of recording replayed
    training_steps_per_s: float | None = None  # live: training steps per wall second while training


class Process(_Section):
    pid: int | None
    threads: int
    exitcode: int | None = None


class RunMetrics(_Section):
    """One run's metrics.json (schema version 3)."""

    schema_version: Literal[3] = SCHEMA_VERSION
    tool: str  # "wvn-plugins 0.1.0": the program and version that wrote it
    written_at: str | None  # ISO 8601, UTC; None in a file upgraded from version 1
    host: str | None  # the machine's name; None in a file upgraded from version 1
    runtime: Literal["replay", "live"]
    source: str  # the recording's absolute path, or the live source's name
    t_start: float | None = None  # s: the first stamp of the recording (source); None: unknown (upgraded file)
    config: dict[str, Any]  # the run's config, fully resolved (`wvn config show`)
    finished: bool  # the recording or source ended and everything was learned from
    interrupted: bool  # stopped early by a signal (or, live, the learning process stopping)
    stopped_by: str | None = None  # live: "end of source", "duration", "SIGINT", "SIGTERM", "error", ...
    error: str | None = None  # the error that ended the run, "Type: message"
    frames: Frames | None  # None: written by the live learning process after the feature process died
    states: int | None = None  # live: robot states received
    weight_syncs: int | None = None  # live: weight hand-overs the feature process received
    skipped: dict[str, int]  # skips by cause (docs/reliability.md)
    skip_details: dict[str, list[str]]  # the first messages of each cause
    mission: Mission
    training: Training
    threshold: float  # the model's threshold at the end
    evaluation: Evaluation | None = None  # with labels in the recording
    timings_ms: dict[str, TimingStats]
    throughput: Throughput
    processes: dict[str, Process] | None = None  # live: "feature" and "learner"

    def to_json(self) -> str:
        return json.dumps(self.model_dump(), indent=1)

    def start(self) -> float:
        """The stamp that times shown to a person count from: `t_start`, else the first one the file holds."""
        if self.t_start is not None:
            return self.t_start
        firsts = [times[0] for times in (self.mission.curve.t, self.training.t,
                                         self.evaluation.t if self.evaluation else []) if times]
        return min(firsts, default=0.0)


def header() -> dict[str, str]:
    """What every written file says about its writer: tool, time, host."""
    from .. import __version__

    return {"tool": f"wvn-plugins {__version__}", "written_at": datetime.datetime.now(datetime.UTC).isoformat(),
            "host": platform.node()}


def read_metrics(path: str | Path) -> RunMetrics:
    """Read a metrics.json through the schema; files of version 2 and version 1 replay files are upgraded."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise CheckpointError(f"metrics '{path}' cannot be read: {getattr(exc, 'strerror', None) or exc}") from None
    version = data.get("schema_version", 1) if isinstance(data, dict) else None
    if version == 1 and "recording" in data:
        data = _upgrade_v2(_upgrade_replay_v1(data))
    elif version == 2:
        data = _upgrade_v2(data)
    elif version != SCHEMA_VERSION:
        what = "a live run's version 1" if version == 1 else f"schema version {version!r}"
        raise CheckpointError(f"metrics '{path}' is {what}; this wvn reads versions 2 and {SCHEMA_VERSION} "
                              "(and version 1 of `wvn run`)")
    try:
        return RunMetrics.model_validate(data)
    except ValidationError as exc:
        raise CheckpointError(f"metrics '{path}' does not follow schema version {SCHEMA_VERSION}: "
                              f"{exc.errors()[0]['loc']}: {exc.errors()[0]['msg']}") from None


def _upgrade_replay_v1(data: dict) -> dict:
    """A version 1 file of `wvn run` (wvn 0.1.0) in the shape of version 2."""
    out = {k: v for k, v in data.items() if k != "recording"}
    return {**out, "schema_version": 2, "tool": "wvn-plugins 0.1.0", "written_at": None, "host": None,
            "runtime": "replay", "source": data["recording"], "interrupted": data.get("interrupted", False),
            "evaluation": data.get("evaluation") or None}


def _upgrade_v2(data: dict) -> dict:
    """A version 2 file in the shape of version 3: `threshold_kept` is named `threshold_unchanged_steps`."""
    training = dict(data.get("training") or {})
    if "threshold_kept" in training:
        training["threshold_unchanged_steps"] = training.pop("threshold_kept")
    return {**data, "schema_version": SCHEMA_VERSION, "training": training}
