"""Controlling a live run from another thread, as a ROS node's services do: status, pause and resume
learning, save the model or the learner's whole state as it is now, infer with a saved model."""

from __future__ import annotations

import threading
import time

import pytest
import torch

from tests.support import scenes
from tests.support.waiting import wait_for
from wvn_plugins.config import load_config
from wvn_plugins.core import checkpoint
from wvn_plugins.core.errors import CheckpointError
from wvn_plugins.data.sources import RecordingPlayback
from wvn_plugins.learning.learner import Learner
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.pipeline.build import construct
from wvn_plugins.runtime.live import LiveError, LiveRun
from wvn_plugins.runtime.live.learning_process import CHECKPOINT

CONFIG = ["runtime.overlays=0", "runtime.checkpoint_period=1000", "runtime.weight_sync_period=0.3"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=14.0)
    return path


def test_a_live_run_is_paused_saved_loaded_and_resumed_from_another_thread(walk, tmp_path):
    live = LiveRun(load_config("offline", CONFIG), RecordingPlayback(walk, speed=1.0), tmp_path / "out")
    seen: dict = {}

    def operator():
        try:
            with pytest.raises(LiveError, match="not running yet"):
                live.status()  # the learning process takes seconds to start
            wait_for(lambda: live.running and live.status().steps >= 5, 60, "training steps")
            live.pause_learning(True)
            time.sleep(0.5)  # steps taken before the pause may still be on their way
            paused = live.status()
            time.sleep(1.5)  # at 10 steps/s, 15 steps would be taken unpaused
            seen["paused"] = (paused, live.status())
            seen["saved_steps"] = live.save_model(tmp_path / "saved" / "paused.pt")
            seen["checkpoint_steps"] = live.save_checkpoint(tmp_path / "saved" / "paused_checkpoint.pt")
            live.pause_learning(False)
            seen["resumed"] = wait_for(lambda: (s := live.status()).steps > paused.steps + 5 and s, 30,
                                       "training after resume")
            with pytest.raises(CheckpointError, match="missing.pt"):
                live.load_model(tmp_path / "missing.pt")
            live.load_model(tmp_path / "saved" / "paused.pt")
            seen["loaded"] = live.status()
            live.pause_learning(False)
            seen["learning_again"] = live.status()
            with pytest.raises(LiveError, match="could not save"):
                live.save_model(tmp_path / "no such folder" / "model.pt")
        except BaseException as exc:  # reported by the test below
            seen["error"] = exc

    (tmp_path / "saved").mkdir()
    thread = threading.Thread(target=operator)
    thread.start()
    metrics = live.run()
    thread.join(timeout=30)
    assert "error" not in seen, repr(seen.get("error"))
    before, after = seen["paused"]
    assert before.paused and after.paused and after.steps == before.steps >= 5
    assert after.frames_processed > before.frames_processed  # inference goes on while learning is paused
    assert seen["saved_steps"] == after.steps == load_model(tmp_path / "saved" / "paused.pt")[2]["steps"]
    assert not seen["resumed"].paused and seen["resumed"].model is None
    # the checkpoint: the learner's whole state, from which a Learner is built as it stood
    saved = checkpoint.load(tmp_path / "saved" / "paused_checkpoint.pt", CHECKPOINT)
    assert saved["steps"] == seen["checkpoint_steps"] == after.steps and saved["config"]["backbone"]
    learner = Learner(live.config, live.source.robot, live.cameras, live.pipeline.backbone.dim,
                      construct(live.pipeline.registry.get("score", live.config.score.name), live.config, torch.device("cpu")),
                      torch.device("cpu"))
    learner.load_state_dict(saved["learner"])
    assert learner.trainer.steps == after.steps and len(learner.mission) > 0
    loaded = seen["loaded"]
    assert loaded.paused and loaded.model == str(tmp_path / "saved" / "paused.pt")
    saved_threshold = float(load_model(tmp_path / "saved" / "paused.pt")[1].threshold)
    assert loaded.threshold == pytest.approx(saved_threshold)
    assert not seen["learning_again"].paused and seen["learning_again"].model is None
    assert metrics["finished"] and metrics["training"]["steps"] > seen["resumed"].steps
    with pytest.raises(LiveError, match="has ended"):
        live.save_model(tmp_path / "late.pt", timeout=1.0)


def test_control_from_the_runs_own_thread_is_refused(walk, tmp_path):
    refused = []

    def on_prediction(event):
        if not refused:
            with pytest.raises(LiveError, match="other threads"):
                live.status()
            refused.append(True)

    live = LiveRun(load_config("offline", CONFIG), RecordingPlayback(walk, speed=4.0), tmp_path / "out",
                   on_prediction=on_prediction, duration=3.0)
    live.run()
    assert refused
