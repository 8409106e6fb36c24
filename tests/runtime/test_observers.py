"""Observers in a run: `on_run_started` with the output folder and whether the run resumes (issue 18 item 16),
and the built-in `rerun` observer's recording, read back with Rerun's own reader (issue 21)."""

from __future__ import annotations

import json
import types

import numpy as np
import pytest

from tests.support import scenes
from wvn_plugins import Observer, hookimpl
from wvn_plugins.cli import main as wvn
from wvn_plugins.config import load_config
from wvn_plugins.data.sources import RecordingPlayback
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.runtime.live import LiveRun
from wvn_plugins.runtime.replay import Replay, resume_replay

FAST = ["runtime.overlays=0", "runtime.checkpoint_period=1000"]


class Witness(Observer):
    """Keeps every event of the run it is built for; each run builds its own."""

    name = "witness"
    built: list[Witness] = []

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.events: list[tuple[str, object]] = []
        Witness.built.append(self)

    def on_run_started(self, event):
        self.events.append(("started", event))

    def on_frame_processed(self, event):
        self.events.append(("frame", event))

    def on_mission_updated(self, event):
        self.events.append(("mission", event))

    def on_run_finished(self, summary):
        self.events.append(("finished", summary))

    def of(self, kind: str) -> list:
        return [event for k, event in self.events if k == kind]


@pytest.fixture
def witness():
    registry = get_registry()
    module = types.ModuleType("witness_plugin")
    module.register_observers = hookimpl(lambda register: register(Witness))
    registry.add(module, "witness-dist", "1.0")
    Witness.built.clear()
    yield Witness
    registry.manager.unregister(module)
    registry.plugins["observer"].pop("witness", None)


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=4.0, t0=1.7e9)  # 40 frames, stamps as a converted bag's
    return path


def test_observers_learn_the_output_folder_at_the_start_and_whether_the_run_resumes(witness, walk, tmp_path):
    out = tmp_path / "run"
    config = load_config("offline", [*FAST, "observers.witness.enabled=true", "observers.rerun.enabled=true"])
    first = Replay(config, walk, out, progress=False, stop_at=2.0).run()
    (observer,) = witness.built
    (started,) = observer.of("started")
    assert observer.events[0][0] == "started"  # before any frame
    assert started.out_dir == str(out) and started.resumed is False and started.runtime == "replay"
    assert set(started.cameras) == {"front"} and started.t_start == 1.7e9 and started.labels
    assert started.robot.footprint_width == 0.6 and started.config["observers"]["witness"]["enabled"]
    frames = observer.of("frame")
    assert len(frames) == first["frames"]["processed"] and frames[0].segment_map.shape == (224, 224)
    assert all(f.threshold is not None for f in frames) and any(f.scores for f in frames)
    missions = observer.of("mission")
    assert len(missions) >= 2 and len(missions[-1].node_positions) == len(missions[-1].node_labels)
    assert sum(len(m.footprints) for m in missions) > 0 and all(m.footprints.shape[1:] == (4, 3) for m in missions)

    second = resume_replay(out, progress=False)
    resumed = witness.built[1]
    (started,) = resumed.of("started")
    assert started.resumed is True and started.out_dir == str(out)
    assert len(resumed.of("frame")) == second["frames"]["processed"] - first["frames"]["processed"] > 0
    assert resumed.of("finished")[0].out_dir == str(out)
    # the rerun observer kept its first file and wrote the rest beside it, as one recording
    assert recording_id(out / "run.rrd") == recording_id(out / "run.resumed-1.rrd")
    assert read_rrd(out / "run.resumed-1.rrd")[1][0] > 2.0 > read_rrd(out / "run.rrd")[1][1]
    get_registry().plugins["observer"].pop("witness")  # a model is used where its observers are not installed
    config, _, _ = load_model(out / "model.pt")
    assert config.observers == {}


# --- the rerun observer ------------------------------------------------------------------------------


def read_rrd(path, index: str = "recording"):
    """Each entity's rows on the timeline `index` (the times it holds data at) and the range of that timeline,
    read with Rerun's own reader (its dataframe API, over a local catalog server)."""
    import rerun as rr

    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()  # held while the query runs: the dataset's queries go through it
        dataset = client.get_dataset("run")
        table = dataset.reader(index=index).to_arrow_table()
    rows: dict[str, int] = {}
    temporal = {f.name for f in table.schema
                if (f.metadata or {}).get(b"rerun:kind") == b"data"}
    for field in table.schema:
        meta = field.metadata or {}
        if field.name in temporal and meta.get(b"rerun:component", b"").endswith((b":blob", b":scalars", b":buffer",
                                                                                  b":translation", b":positions",
                                                                                  b":vertex_positions", b":strips")):
            column = table.column(field.name)
            entity = meta[b"rerun:entity_path"].decode()
            rows[entity] = max(rows.get(entity, 0), column.length() - column.null_count)
    times = [t.total_seconds() if index == "recording" else t for t in table.column(index).to_pylist()
             if t is not None]
    return rows, (min(times), max(times))


def recording_id(path) -> str:
    import rerun as rr

    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()
        (segment,) = client.get_dataset("run").segment_ids()
    return segment


def test_the_rerun_observer_writes_the_run_on_the_recordings_time_line(walk, tmp_path):
    out, rrd = tmp_path / "run", tmp_path / "view" / "walk.rrd"
    assert wvn(["run", "offline", "--recording", str(walk), "--out", str(out), "--quiet", "--rerun", str(rrd),
                *[f"--set={s}" for s in FAST]]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["skipped"].get("observer_error") is None
    rows, (first, last) = read_rrd(rrd)
    frames, steps = metrics["frames"]["processed"], metrics["training"]["steps"]
    for entity in ("/world/robot/front/image", "/world/robot/front/traversability", "/world/robot/front/confidence",
                   "/cameras/front/segments", "/world/robot", "/timings/backbone"):
        assert rows[entity] == frames, entity
    by_step, (first_step, last_step) = read_rrd(rrd, index="step")
    for entity in ("/curves/loss/total", "/curves/loss/trav", "/curves/loss/reco", "/curves/threshold"):
        assert by_step[entity] == steps > 10, entity
    assert (first_step, last_step) == (metrics["training"]["step"][0], metrics["training"]["step"][-1])
    assert rows["/curves/auroc"] == len(metrics["evaluation"]["auroc"]) > 0
    footprints = [e for e in rows if e.startswith("/world/footprints/")]
    assert len(footprints) >= 2 and rows["/world/mission/nodes"] == sum(n > 0 for n in metrics["mission"]["curve"]["nodes"])
    assert rows["/world/path"] >= 2
    # time since the recording's first stamp (1.7e9 here), not the stamps
    step_t = np.asarray(metrics["training"]["t"]) - metrics["t_start"]
    assert first == pytest.approx(0.0, abs=0.11) and last == pytest.approx(max(step_t.max(), 3.9), abs=0.11)


def test_the_rerun_observer_works_in_the_live_runtime(walk, tmp_path):
    rrd = tmp_path / "live.rrd"
    config = load_config("offline", [*FAST, "observers.rerun.enabled=true", f"observers.rerun.params.path={rrd}",
                                     "runtime.weight_sync_period=0.5"])
    metrics = LiveRun(config, RecordingPlayback(walk, speed=2.0), tmp_path / "live").run()
    assert metrics["finished"] and not metrics["skipped"].get("observer_error")
    rows, (first, last) = read_rrd(rrd)
    assert rows["/world/robot/front/image"] == metrics["frames"]["processed"]
    assert read_rrd(rrd, index="step")[0]["/curves/loss/total"] == metrics["training"]["steps"] > 0
    assert rows["/world/mission/nodes"] >= 1 and any(e.startswith("/world/footprints/") for e in rows)
    assert 0.0 <= first < last <= 4.5
