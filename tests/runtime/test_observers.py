"""Observers in a run: `on_run_started` with the output folder and whether the run resumes (issue 18 item 16),
and the built-in `rerun` observer's recording, read back with Rerun's own reader (issue 21): of a replay, of the
live runtime, of `wvn navigate`'s closed loop, and streamed to a real Rerun gRPC server."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import types

import numpy as np
import pytest

from tests.support import scenes
from wvn_plugins import Observer, colorize, hookimpl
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

    def on_navigation_step(self, event):
        self.events.append(("step", event))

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


def test_the_rerun_observer_writes_the_run_on_the_recordings_time_line(walk, tmp_path, capsys):
    out, rrd = tmp_path / "run", tmp_path / "view" / "walk.rrd"
    assert wvn(["run", "offline", "--recording", str(walk), "--out", str(out), "--quiet", "--rerun", str(rrd),
                *[f"--set={s}" for s in FAST]]) == 0
    (wrote,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("wrote: ")]
    assert wrote.endswith(f", {rrd}")  # the closing summary names the recording it wrote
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


def test_the_rerun_observer_draws_the_closed_loops_map_plan_goal_and_commands(witness, tmp_path, capsys):
    out, rrd = tmp_path / "nav", tmp_path / "nav.rrd"
    failing = types.ModuleType("failing_navigation_observer")

    def on_navigation_step(event):
        raise ValueError("no steps today")

    failing.on_navigation_step = hookimpl(on_navigation_step)  # type: ignore[attr-defined]
    get_registry().add(failing, "failing-dist", "2.0")
    try:
        assert wvn(["navigate", "offline", "--baseline", "oracle", "--teach", "30", "--size", "96x72", "--goals", "1",
                    "--out", str(out), "--quiet", "--rerun", str(rrd), "--set", "observers.witness.enabled=true"]) == 0
    finally:
        get_registry().manager.unregister(failing)
    printed = capsys.readouterr()
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["observer_outputs"] == [str(rrd)] and printed.out.rstrip().endswith(f"; wrote {rrd}")
    (observer,) = witness.built
    (started,) = observer.of("started")
    assert started.runtime == "navigate" and started.t_start == 0.0 and not started.resumed
    steps, (goal,) = observer.of("step"), metrics["goals"]
    plans = [s for s in steps if s.replanned]
    assert len(steps) == metrics["timings_ms"]["loop"]["n"] > 20 and len(plans) == metrics["timings_ms"]["planning"]["n"]
    assert all(s.goal == tuple(goal["goal"]) and s.goal_index == 0 for s in steps) and goal["status"] == "reached"
    assert np.hypot(*np.subtract(steps[-1].pose[:2], goal["goal"])) < 1.0  # the last step is near the goal it reached
    assert observer.of("finished")[0].metrics["summary"]["reached"] == 1
    # a raising module observer: counted once a step, named once on stderr, and the run went on
    assert metrics["observer_errors"]["count"] == len(steps)
    assert "failing-dist" in metrics["observer_errors"]["first"][0] and "ValueError: no steps today" in printed.err
    assert printed.err.count("no steps today") == 1

    rows, (first, last) = read_rrd(rrd)
    assert rows["/world/robot"] == rows["/curves/command/forward"] == rows["/curves/command/turn"] == len(steps)
    assert rows["/world/map"] == sum(s.grid is not None for s in plans) > 5
    assert rows["/world/plan"] == sum(s.path is not None for s in plans) and rows["/world/goal"] == 1
    assert first == 0.0 and last == pytest.approx(steps[-1].t, abs=1e-3)
    # each step's camera image, and the traversability and confidence the baseline gave the mapper for it
    perceived = metrics["timings_ms"]["perception"]["n"]
    assert len(steps) == perceived and all(set(s.images) == set(s.predictions) == {"front"} for s in steps)
    image, prediction = steps[-1].images["front"], steps[-1].predictions["front"]
    assert image.shape == (72, 96, 3) and prediction.traversability.shape == prediction.confidence.shape == (72, 96)
    for layer in ("image", "traversability", "confidence"):
        assert rows[f"/world/robot/front/{layer}"] == perceived, layer
    # the last ones as the viewer decodes them: the image, and the traversability in the map's colours (JPEG: near)
    assert np.abs(last_image(rrd, "image") - image.astype(float)).mean() < 8
    colours = colorize(prediction.traversability, 0.5).astype(float)
    assert prediction.traversability.min() < 0.5 < prediction.traversability.max()  # both colours of the scale
    assert np.abs(last_image(rrd, "traversability") - colours).mean() < 8
    # the last map, as the viewer gets it: a texture of the grid's cells on the ground under the grid's extent
    grid = plans[-1].grid
    texture, size, corners, uv = last_map(rrd)
    assert size == (grid.shape[1], grid.shape[0])
    texture = texture.reshape(*grid.shape, 3)
    grey = (texture == (150, 150, 150)).all(-1)
    assert np.array_equal(grey, ~grid.known) and 0 < grey.mean() < 1  # unknown cells, and only those, grey
    known = grid.traversability
    assert (texture[known < 0.1][:, 0] > texture[known < 0.1][:, 2]).all()  # obstacles red
    assert (texture[known > 0.9][:, 2] > texture[known > 0.9][:, 0]).all()  # open ground blue
    x0, x1, y0, y1 = grid.extent()
    assert np.allclose(corners[:, :2], [[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    assert np.allclose(uv[0], [0, 0]) and np.allclose(uv[2], [1, 1])  # texture row 0 (Rerun's top) at the grid's y0


def last_image(path, layer: str) -> np.ndarray:
    """The last logged `layer` of the front camera in a recording, decoded from its JPEG (H x W x 3 float)."""
    import io

    import rerun as rr
    from PIL import Image

    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()
        table = client.get_dataset("run").reader(index="recording").to_arrow_table()
    blobs = [v for v in table.column(f"/world/robot/front/{layer}:EncodedImage:blob").to_pylist() if v is not None]
    return np.asarray(Image.open(io.BytesIO(bytes(blobs[-1][0]))).convert("RGB"), float)


def last_map(path):
    """The last `world/map` mesh of a recording: its texture bytes, (width, height), corners and texture coordinates."""
    import rerun as rr

    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        client = server.client()
        table = client.get_dataset("run").reader(index="recording").to_arrow_table()

    def last(component):
        values = [v for v in table.column(f"/world/map:Mesh3D:{component}").to_pylist() if v is not None]
        return values[-1][0] if component.startswith("albedo") else values[-1]

    fmt = last("albedo_texture_format")
    texture = np.array(last("albedo_texture_buffer"), np.uint8)
    return texture, (fmt["width"], fmt["height"]), np.array(last("vertex_positions")), np.array(last("vertex_texcoords"))


def test_a_run_streamed_with_rerun_connect_arrives_at_a_rerun_grpc_server(walk, tmp_path, capsys):
    """`--rerun-connect` to a real Rerun gRPC server (the `rerun` binary of rerun-sdk), which saves what it receives;
    the saved stream is read back. `--report` writes report.html beside."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    received = tmp_path / "received.rrd"
    server = subprocess.Popen([sys.executable, "-m", "rerun_cli", "--serve-grpc", "--port", str(port), "--bind",
                               "127.0.0.1", "--save", str(received)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    try:
        wait_for(lambda: listening(port), "the Rerun server to listen")
        out = tmp_path / "run"
        assert wvn(["run", "offline", "--recording", str(walk), "--out", str(out), "--quiet", "--rerun-connect", url,
                    "--report", *[f"--set={s}" for s in FAST]]) == 0
        metrics = json.loads((out / "metrics.json").read_text())
        assert not metrics["skipped"].get("observer_error") and not (out / "run.rrd").exists()  # streamed, not saved
        (wrote,) = [line for line in capsys.readouterr().out.splitlines() if line.startswith("wrote: ")]
        assert wrote.endswith(f", {url}, {out / 'report.html'}") and (out / "report.html").stat().st_size > 10_000
        sizes: list[int] = []  # the server writes as it receives: wait until the file stops growing
        wait_for(lambda: sizes.append(received.stat().st_size if received.exists() else 0) or
                 (len(sizes) > 3 and sizes[-1] == sizes[-4] > 0), "the server to save the stream", period=0.5)
    finally:
        stop(server)
    rows, (first, last) = read_rrd(received)
    frames = metrics["frames"]["processed"]
    assert rows["/world/robot/front/image"] == rows["/world/robot"] == frames > 10
    assert read_rrd(received, index="step")[0]["/curves/loss/total"] == metrics["training"]["steps"] > 0
    assert first == pytest.approx(0.0, abs=0.11) and 3.0 < last < 4.5


def wait_for(condition, what: str, timeout: float = 30.0, period: float = 0.1) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout:g} s for {what}")
        time.sleep(period)


def listening(port: int) -> bool:
    with socket.socket() as client:
        return client.connect_ex(("127.0.0.1", port)) == 0


def stop(process: subprocess.Popen) -> None:
    """Stop the server and the binary its Python launcher started: the process group started for it alone."""
    os.killpg(process.pid, signal.SIGTERM)
    process.wait(timeout=10)
