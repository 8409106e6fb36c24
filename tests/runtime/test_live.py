"""The live runtime: two OS processes on a recording played in wall-clock time; multi-camera in both runtimes.

Recordings are rendered by the tests (tests/support/scenes.py): the walk along a gravel strip
with a wall beside it, seen by a front camera (training, weight 2) and a rear camera
(inference only, weight 1).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import re
import select
import signal
import subprocess
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import psutil
import pytest

from tests.support import scenes
from wvn_plugins import hookimpl
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import InputError
from wvn_plugins.core.geometry import Pose
from wvn_plugins.runtime.live import LiveError, LiveRun, run_live
from wvn_plugins.pipeline.build import build_pipeline
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.data.recording import Recording, RecordingWriter, RobotInfo
from wvn_plugins.runtime.replay import Replay
from wvn_plugins.data.sources import QueueSource, RecordingPlayback
from wvn_plugins.core.types import CameraInfo, RobotState
from tests.support.cli import WVN

FAST = ["runtime.overlays=0", "runtime.checkpoint_period=1000"]
SYNC = ["runtime.weight_sync_period=0.5"]


def rear_camera() -> CameraInfo:
    """The front camera's mounting turned half a turn about the base's z axis: it looks back."""
    front = scenes.camera()
    turn = Pose.from_xyz_quat((0, 0, 0), (0, 0, 1, 0))
    return CameraInfo("rear", front.width, front.height, front.K, turn @ front.T_base_camera,
                      use_for_training=False, weight=1)


def write_two_camera_walk(path: Path, length: float = 8.0, rate: int = 50, fps: int = 10) -> None:
    cameras = [replace(scenes.camera(), weight=2), rear_camera()]
    rng = np.random.default_rng(0)
    with RecordingWriter(path, robot=RobotInfo(0.6, 0.8), cameras=cameras) as writer:
        for k in range(round(length * rate) + 1):
            t = k / rate
            pose = Pose.from_xyz_quat((t, 0.0, 0.0), (0, 0, 0, 1))  # 1 m/s along the strip
            writer.add_state(RobotState(t=t, T_world_base=pose, v=(1.0, 0.0), cmd=(1.0, 0.0)))
            if k % (rate // fps) == 0:
                for camera in cameras:
                    writer.add_frame(camera.name, t, scenes.render(camera, pose, rng)[0])


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    write_two_camera_walk(path)
    return path


class Observer:
    """An observer plugin, registered in this process's registry for one test."""

    def __init__(self):
        self.frames, self.steps = [], []

    @hookimpl
    def on_frame_processed(self, event):
        self.frames.append(event)

    @hookimpl
    def on_training_step(self, event):
        self.steps.append(event)


@pytest.fixture
def observer():
    registry, plugin = get_registry(), Observer()
    registry.manager.register(plugin, name="test-observer")
    yield plugin
    registry.manager.unregister(plugin)


def assert_learned(model_path: Path) -> None:
    """The model scores gravel the walk never saw from here above its threshold and the wall below."""
    config, model, _ = load_model(model_path)
    pipeline = build_pipeline(config)
    image, classes = scenes.render(scenes.camera(), Pose.from_xyz_quat((-1.0, -0.3, 0), (0, 0, 0, 1)),
                                   np.random.default_rng(7))
    prediction = pipeline.predict(model, pipeline.extractor(image), image.shape[:2])
    pipeline.close()
    trav, threshold = prediction.traversability, float(model.threshold)
    assert np.median(trav[classes == scenes.GRAVEL]) > threshold > np.median(trav[classes == scenes.WALL])


def no_children_left() -> bool:
    return not multiprocessing.active_children()


# --- the live runtime -------------------------------------------------------------------------------


def test_live_learns_from_a_recording_played_in_real_time(walk, tmp_path, observer):
    out, predictions, thresholds = tmp_path / "out", [], []

    def collect(event):
        predictions.append(event)
        thresholds.append(float(live.model.threshold))  # of the weights this frame was inferred with

    started = time.monotonic()
    live = LiveRun(load_config("offline", FAST + SYNC), RecordingPlayback(walk, speed=2.0), out, on_prediction=collect)
    metrics = live.run()
    assert metrics["finished"] and metrics["stopped_by"] == "end of source" and metrics["error"] is None
    assert metrics["processes"]["learner"]["exitcode"] == 0 and no_children_left()
    assert metrics["throughput"]["wall_s"] >= 8.0 / 2.0  # played in wall-clock time, not faster
    assert time.monotonic() - started < 120
    # weights went to the feature process during the run, and it inferred with them
    assert metrics["weight_syncs"] >= 2 and thresholds[0] == 0.5  # the untrained model's
    assert len(set(thresholds)) >= 3 and set(thresholds) - {0.5} <= set(metrics["training"]["threshold"])
    training = metrics["training"]
    assert training["steps"] > 15 and len(observer.steps) == training["steps"]
    assert np.mean(training["loss_total"][-5:]) < np.mean(training["loss_total"][:5])
    # both cameras processed; the rear (inference only) is predicted but never a mission node
    frames = metrics["frames"]
    front, rear = frames["per_camera"]["front"], frames["per_camera"]["rear"]
    assert front["processed"] > 20 and rear["processed"] > 10 and rear["inferred"] == rear["processed"]
    assert "sent" not in rear and front["sent"] == frames["sent_to_learner"] > 20
    assert metrics["mission"]["nodes_per_camera"] == {"front": metrics["mission"]["nodes"]}
    assert metrics["mission"]["nodes"] >= 20
    events = {e.frame.camera: e for e in predictions}
    assert events["rear"].prediction is not None and not events["rear"].added_to_mission
    assert len(observer.frames) == len(predictions) == frames["processed"]
    # what other programs read
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["weight_syncs"] == metrics["weight_syncs"] and saved["timings_ms"]["training_step"]["median"] > 0
    assert (out / "learning_curves.png").stat().st_size > 10_000
    assert_learned(out / "model.pt")


def test_sigkill_of_the_learning_process_stops_the_feature_process_with_an_error(walk, tmp_path):
    out = tmp_path / "out"
    killed = {}

    def kill_after_training(event):
        if live.counts["weight_syncs"] >= 1 and not killed:
            os.kill(live.learner_pid, signal.SIGKILL)
            killed["at"] = time.monotonic()

    live = LiveRun(load_config("offline", FAST + SYNC), RecordingPlayback(walk, speed=1.0), out,
                   on_prediction=kill_after_training)
    with pytest.raises(LiveError) as info:
        live.run()
    assert killed and time.monotonic() - killed["at"] < 5.0
    message = str(info.value)
    assert f"the learning process (pid {live.learner_pid}) was killed by SIGKILL" in message
    assert f"{out / 'model.pt'} holds the weights it handed over last" in message
    assert no_children_left()
    load_model(out / "model.pt")
    saved = json.loads((out / "metrics.json").read_text())
    assert "SIGKILL" in saved["error"] and not saved["finished"] and saved["frames"]["processed"] > 0


def test_sigterm_to_the_learning_process_stops_the_run_as_an_interrupt(walk, tmp_path):
    out = tmp_path / "out"

    def terminate_after_a_hand_over(event):
        if live.counts["weight_syncs"] == 1 and not sent:
            os.kill(live.learner_pid, signal.SIGTERM)
            sent.append(live.learner_pid)

    sent = []
    live = LiveRun(load_config("offline", FAST + SYNC), RecordingPlayback(walk, speed=1.0), out,
                   on_prediction=terminate_after_a_hand_over)
    metrics = live.run()
    assert sent and metrics["interrupted"] and not metrics["finished"]
    assert metrics["stopped_by"] == "the learning process received SIGTERM" and metrics["error"] is None
    assert metrics["processes"]["learner"]["exitcode"] == 0 and no_children_left()
    assert load_model(out / "model.pt")[2]["steps"] == metrics["training"]["steps"] > 0


def test_an_exception_in_the_feature_process_stops_the_learner_which_saves_its_model(walk, tmp_path):
    out = tmp_path / "out"

    def fail(event):
        if event.frame.t > 2.0:
            raise RuntimeError("the planner fell over")

    with pytest.raises(RuntimeError, match="the planner fell over"):
        run_live(load_config("offline", FAST + SYNC), RecordingPlayback(walk, speed=2.0), out, on_prediction=fail)
    assert no_children_left()
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["error"] == "RuntimeError: the planner fell over" and saved["processes"]["learner"]["exitcode"] == 0
    assert saved["mission"]["nodes"] > 0  # the learner reported before it stopped
    load_model(out / "model.pt")


def test_progress_lines_say_how_far_the_run_is_only_when_asked(walk, tmp_path, capfd):
    run_live(load_config("offline", FAST + SYNC), RecordingPlayback(walk, speed=2.0), tmp_path / "quiet", duration=1.5)
    assert "live " not in capfd.readouterr().err
    metrics = run_live(load_config("offline", FAST + SYNC), RecordingPlayback(walk, speed=2.0), tmp_path / "out",
                       progress_period=0.5)
    lines = [line for line in capfd.readouterr().err.splitlines() if line.startswith("live ")]
    assert len(lines) >= 4, lines  # the 8 s walk at twice real time: about 4 s
    found = [re.match(r"live (\d+) s: (\d+) frames processed \([\d.]+/s\) of (\d+) received, recording time "
                      r"([\d.]+) s, (\d+) training steps", line) for line in lines]
    assert all(found), lines
    processed, steps, recording = ([float(m.group(i)) for m in found] for i in (2, 5, 4))
    assert processed == sorted(processed) and steps == sorted(steps) and recording == sorted(recording)
    assert processed[-1] <= metrics["frames"]["processed"] and 0 < recording[-1] <= 8.0 and steps[-1] > 0
    assert "threshold " in lines[-1]


def test_an_exception_in_the_learning_process_is_reported_with_its_message(walk, tmp_path):
    out = tmp_path / "out"

    def block(event) -> None:  # once the run has its (new, empty) folder: where the learner writes its model,
        (out / "model.pt").mkdir(exist_ok=True)  # a folder, so it cannot

    with pytest.raises(LiveError) as info:
        run_live(load_config("offline", FAST), RecordingPlayback(walk, speed=1.0), out, duration=1.0,
                 on_prediction=block)
    message = str(info.value)
    assert "the learning process (pid" in message and "failed: CheckpointError: cannot write wvn-model" in message
    assert str(out / "model.pt") in message and no_children_left()
    assert "Traceback" in str(info.value.__cause__)  # the learner's traceback travels along (wvn --debug)


def start_cli(walk, out, *extra):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([WVN, "live", "offline", "--recording", str(walk), "--out", str(out), "--speed", "1",
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    ready, _, _ = select.select([proc.stdout], [], [], 180)
    line = proc.stdout.readline() if ready else ""
    if not line.startswith("live: "):
        proc.kill()
        pytest.fail(f"wvn live did not start: {line!r} {proc.communicate()[1]}")
    words = line.split()
    return proc, int(words[words.index("learning") + 3]), line


def wait_gone(pid: int, timeout: float) -> float:
    """Seconds until `pid` has exited (a zombie counts as exited); fails after `timeout`."""
    start = time.monotonic()
    while time.monotonic() - start < timeout:
        try:
            if psutil.Process(pid).status() == psutil.STATUS_ZOMBIE:
                break
        except psutil.NoSuchProcess:
            break
        time.sleep(0.05)
    else:
        pytest.fail(f"process {pid} still runs {timeout} s later")
    return time.monotonic() - start


def test_cli_sigint_stops_both_processes_and_keeps_the_model(walk, tmp_path):
    out = tmp_path / "out"
    proc, learner, line = start_cli(walk, out, "--set", "runtime.weight_sync_period=0.5")
    assert f"feature process pid {proc.pid}" in line
    time.sleep(3.0)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert stdout.startswith("SIGINT: ") and "wrote:" in stdout  # start_cli read the first line
    wait_gone(learner, 5.0)
    saved = json.loads((out / "metrics.json").read_text())
    assert saved["interrupted"] and not saved["finished"] and saved["processes"]["learner"]["exitcode"] == 0
    assert saved["training"]["steps"] > 0
    payload = load_model(out / "model.pt")[2]
    assert payload["steps"] == saved["training"]["steps"]  # the learner's last weights, not an older hand-over


def test_sigkill_of_the_feature_process_stops_the_learner_which_saves_its_model(walk, tmp_path):
    out = tmp_path / "out"
    proc, learner, _ = start_cli(walk, out, "--set", "runtime.weight_sync_period=0.5")
    said: list[tuple[float, str]] = []  # (when, line) of what reaches stderr
    reader = threading.Thread(target=lambda: said.extend((time.monotonic(), line) for line in proc.stderr))
    reader.start()
    time.sleep(2.0)
    proc.kill()
    killed = time.monotonic()
    wait_gone(learner, 30.0)  # how long its interpreter then takes to exit is the machine's, not a promise
    reader.join(timeout=30)  # the learner held the pipes too: they close with it
    proc.communicate(timeout=30)
    stderr = "".join(line for _, line in said)
    assert f"the feature process (pid {proc.pid}) is gone" in stderr
    assert f"the learning process (pid {learner}) wrote {out / 'model.pt'}" in stderr
    # docs/live.md: it notices within 50 ms, then saves and says so
    assert next(when for when, line in said if "is gone" in line) - killed < 5.0
    load_model(out / "model.pt")
    assert "is gone" in json.loads((out / "metrics.json").read_text())["error"]


def test_bad_arguments_fail_before_any_process_starts(walk, tmp_path):
    config = load_config("offline")
    with pytest.raises(LiveError, match="does not implement"):
        run_live(config, object(), tmp_path)
    with pytest.raises(LiveError, match="duration = -1"):
        run_live(config, RecordingPlayback(walk), tmp_path, duration=-1)
    with pytest.raises(InputError, match="speed = 0"):
        RecordingPlayback(walk, speed=0)
    assert no_children_left()


# --- sources ------------------------------------------------------------------------------------------


def queue_source(**kwargs) -> QueueSource:
    return QueueSource(RobotInfo(0.6, 0.8), [scenes.camera()], **kwargs)


IMAGE = np.zeros((scenes.HEIGHT, scenes.WIDTH, 3), np.uint8)


def test_queue_source_checks_what_it_is_fed():
    source = queue_source()
    with pytest.raises(InputError, match="camera 'left'; cameras: front"):
        source.put_frame("left", 0.0, IMAGE)
    with pytest.raises(InputError, match=f"image of 64x48; expected {scenes.WIDTH}x{scenes.HEIGHT}"):
        source.put_frame("front", 0.0, np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(InputError, match="t = nan"):
        source.put_frame("front", math.nan, IMAGE)
    with pytest.raises(InputError, match="dtype float64"):
        source.put_frame("front", 0.0, IMAGE.astype(float))
    with pytest.raises(InputError, match="got a tuple; expected a RobotState"):
        source.put_state((0.0, 1.0))
    with pytest.raises(InputError, match="max_frames"):
        queue_source(capacity=4, max_frames=4)
    source.put_frame("front", 0.0, IMAGE[..., 0])  # grey is converted
    assert source.get(0).image.shape == IMAGE.shape


def test_queue_source_is_bounded_and_drops_the_oldest_frames():
    source = queue_source(capacity=6, max_frames=2)
    for i in range(5):
        source.put_frame("front", float(i), IMAGE)
        source.put_state(RobotState(t=float(i)))
    source.close()
    source.put_state(RobotState(t=9.0))
    events = []
    while (event := source.get(0)) is not None:
        events.append((type(event).__name__, event.t))
    assert source.finished
    # 10 events into 6 places, at most 2 of them frames: the newest frames and states stay
    assert events == [("RobotState", 1.0), ("RobotState", 2.0), ("Frame", 3.0), ("RobotState", 3.0),
                      ("Frame", 4.0), ("RobotState", 4.0)]
    assert source.skipped == {"source_frame_dropped": 3, "source_state_dropped": 1, "after_close": 1}


def test_queue_source_hands_over_between_threads_in_order_and_wakes_the_reader():
    source = queue_source()

    def produce():
        for i in range(2000):
            source.put_state(RobotState(t=i * 0.01))
        source.close()

    producer = threading.Thread(target=produce)
    producer.start()
    times = []
    while not source.finished:
        event = source.get(timeout=5.0)
        if event is not None:
            times.append(event.t)
    producer.join(timeout=5)
    assert times == [i * 0.01 for i in range(2000)] and not source.skipped
    start = time.monotonic()
    assert source.get(timeout=5.0) is None and time.monotonic() - start < 1.0  # closed: no waiting


def test_recording_playback_plays_in_wall_clock_time(walk):
    source = RecordingPlayback(walk, speed=8.0)
    rec = Recording(walk)
    t0, t1 = rec.time_span()
    start, late, events = time.monotonic(), [], []
    source.start()
    while not source.finished:
        event = source.get(timeout=1.0)
        if event is not None:
            events.append(event)
            late.append(time.monotonic() - start - (event.t - t0) / 8.0)
    assert len(events) == rec.state_count + rec.frame_count("front") + rec.frame_count("rear")
    assert [e.t for e in events] == sorted(e.t for e in events)
    assert min(late) > -0.005  # never early
    assert np.median(late) < 0.1  # and on time, mostly
    assert time.monotonic() - start >= (t1 - t0) / 8.0
    source.close()


# --- multi-camera replay --------------------------------------------------------------------------------


def test_replay_shares_follow_camera_weights_and_rear_frames_never_become_nodes(walk, tmp_path, observer):
    config = load_config("offline", FAST + ["runtime.max_frame_rate=6"])  # of 20 frames per second
    replay = Replay(config, walk, tmp_path, progress=False)
    metrics = replay.run()
    cameras = [e.frame.camera for e in observer.frames]
    front, rear = cameras.count("front"), cameras.count("rear")
    assert front + rear == metrics["frames"]["processed"] >= 45
    assert abs(front - 2 * rear) <= 2  # weights 2 : 1
    assert "front front front" not in " ".join(cameras)  # interleaved
    assert metrics["frames"]["superseded"] >= metrics["frames"]["seen"] - front - rear - 2
    rear_events = [e for e in observer.frames if e.frame.camera == "rear"]
    assert all(e.prediction is not None and not e.added_to_mission for e in rear_events)
    nodes = replay.learner.mission.nodes
    assert len(nodes) > 10 and {node.camera for node in nodes} == {"front"}
