"""The replay runtime end to end on a recording the test writes itself (tests/support/scenes.py)."""

import json
import os
import signal
import subprocess
import time

import numpy as np
import pytest
import torch

from tests.support import scenes
from wvn_plugins.config import load_config
from wvn_plugins.pipeline.build import build_pipeline
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.data.recording import Recording
from wvn_plugins.runtime.replay import resume_replay, run_replay
from tests.support.cli import WVN

FAST = ["runtime.overlays=2", "runtime.checkpoint_period=1000"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=8.0)
    return path


@pytest.fixture(scope="module")
def learned(walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    metrics = run_replay(load_config("offline", FAST), walk, out, progress=False)
    return out, metrics


def test_learned_model_scores_walked_path_above_threshold_and_wall_below(learned):
    out, metrics = learned
    config, model, _ = load_model(out / "model.pt")
    pipeline = build_pipeline(config)
    # a view the walk never had: from beside the start, looking along the path
    image, classes = scenes.render(scenes.camera(), scenes.Pose.from_xyz_quat((-1.0, -0.3, 0), (0, 0, 0, 1)),
                                   np.random.default_rng(7))
    prediction = pipeline.predict(model, pipeline.extractor(image), image.shape[:2])
    pipeline.close()
    trav, threshold = prediction.traversability, float(model.threshold)
    assert np.median(trav[classes == scenes.GRAVEL]) > threshold
    assert np.median(trav[classes == scenes.WALL]) < threshold
    # the confidence separates what was walked from what never was
    assert np.median(prediction.confidence[classes == scenes.GRAVEL]) > np.median(
        prediction.confidence[classes == scenes.WALL])


def test_outputs_and_metrics(learned):
    out, metrics = learned
    saved = json.loads((out / "metrics.json").read_text())
    frames = Recording(saved["source"]).frame_count("front")
    assert saved["finished"] and saved["frames"]["seen"] == saved["frames"]["processed"] == frames
    assert saved["skipped"] == {}
    assert saved["mission"]["nodes"] >= 30 and saved["mission"]["valid_nodes"] >= 0.8 * saved["mission"]["nodes"]
    training = saved["training"]
    assert training["steps"] == len(training["loss_total"]) > 40
    assert np.mean(training["loss_total"][-10:]) < np.mean(training["loss_total"][:10])  # it learned
    assert set(saved["timings_ms"]) >= {"backbone", "subsampler", "pooling", "inference", "training_step"}
    assert saved["evaluation"]["auroc"][-1] > 0.9  # gravel vs wall, against the labels
    assert (out / "learning_curves.png").stat().st_size > 10_000
    assert len(list((out / "overlays").glob("*.png"))) == 2
    payload = torch.load(out / "model.pt", weights_only=True)
    assert payload["kind"] == "wvn-model" and payload["config"]["backbone"]["name"] == "multiscale"


def test_same_recording_and_config_give_the_same_model_bit_for_bit(walk, learned, tmp_path):
    run_replay(load_config("offline", FAST), walk, tmp_path, progress=False)
    a = torch.load(learned[0] / "model.pt", weights_only=True)["model"]["state_dict"]
    b = torch.load(tmp_path / "model.pt", weights_only=True)["model"]["state_dict"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_every_training_step_due_runs_at_its_own_time(learned):
    # steps run beside the next frame's segmentation, yet each keeps its slot on the
    # recording's clock, and the ones due after the last frame still run at the end
    _, metrics = learned
    t = np.asarray(metrics["training"]["t"])
    period = 1.0 / metrics["config"]["learning"]["train_rate"]
    assert np.allclose(np.diff(t), period)  # none skipped or run twice once training began
    end = metrics["throughput"]["recording_s"] + Recording(metrics["source"]).time_span()[0]
    assert end - period < t[-1] <= end + 1e-9


def test_stopped_and_resumed_run_ends_like_an_uninterrupted_one(walk, learned, tmp_path):
    half = run_replay(load_config("offline", FAST), walk, tmp_path, progress=False, stop_at=4.0)
    assert half["interrupted"] and not half["finished"]
    assert 0 < half["mission"]["nodes"] < learned[1]["mission"]["nodes"]
    resumed = resume_replay(tmp_path, progress=False)
    assert resumed["finished"]
    assert resumed["mission"]["nodes"] == learned[1]["mission"]["nodes"]
    assert resumed["training"]["steps"] == learned[1]["training"]["steps"]
    a = torch.load(learned[0] / "model.pt", weights_only=True)["model"]["state_dict"]
    b = torch.load(tmp_path / "model.pt", weights_only=True)["model"]["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # even bit for bit


def test_stuck_stretch_gets_low_labels(tmp_path):
    path = tmp_path / "recording"
    scenes.write_walk(path, length=6.0, stuck=(2.5, 3.0))
    from wvn_plugins.runtime.replay import Replay

    replay = Replay(load_config("offline", FAST), path, tmp_path / "out", progress=False)
    replay.run()
    footprints = replay.learner.supervision
    taus = {round(float(fp.centre[0]), 1): fp.tau for fp in footprints.footprints}
    assert min(taus.values()) < 0.2  # the stuck spot is in the last window of the track
    track = [node for node in replay.learner.supervision.nodes]
    bad = [n.tau for n in track if 2.6 <= n.T_world_base.translation[0] <= 3.0]
    good = [n.tau for n in track if n.T_world_base.translation[0] >= 4.5]
    assert bad and good and max(bad) < 0.3 < 0.9 < min(good)


def test_cli_run_sigint_keeps_what_was_learned_and_resumes_exactly(walk, learned, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen([WVN, "run", "offline", "--recording", str(walk), "--out", str(out), "--quiet",
                             "--set", "runtime.checkpoint_period=0.5", "--set", "runtime.overlays=0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 120
    while not (out / "checkpoint.pt").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    if proc.returncode == 0:
        pytest.skip("the run finished before the interrupt landed")
    assert proc.returncode == 130, stderr
    assert "interrupted" in stdout and f"resume with: wvn run --resume {out}" in stdout
    assert (out / "model.pt").exists() and json.loads((out / "metrics.json").read_text())["finished"] is False
    done = subprocess.run([WVN, "run", "--resume", str(out), "--quiet"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert f"finished: {Recording(walk).frame_count('front')} frames seen" in done.stdout
    # the interrupt landed between events, so the resumed run ends bit for bit like an uninterrupted one
    a = torch.load(learned[0] / "model.pt", weights_only=True)["model"]["state_dict"]
    b = torch.load(out / "model.pt", weights_only=True)["model"]["state_dict"]
    assert all(torch.equal(a[k], b[k]) for k in a)
    again = subprocess.run([WVN, "run", "--resume", str(out)], capture_output=True, text=True, env=env)
    assert again.returncode == 2 and "already finished" in again.stderr


def test_cli_predict_writes_trav_and_conf_per_image(learned, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(3)
    import cv2

    for i in range(3):
        image, _ = scenes.render(scenes.camera(), scenes.Pose.from_xyz_quat((i, 0, 0), (0, 0, 0, 1)), rng)
        cv2.imwrite(str(images / f"view{i}.png"), image[..., ::-1])
    (images / "broken.png").write_bytes(b"\x89PNG not really")
    out = tmp_path / "pred"
    result = subprocess.run([WVN, "predict", "--model", str(learned[0] / "model.pt"), "--images", str(images),
                             "--out", str(out), "--quiet"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "3 images" in result.stdout and "broken.png" in result.stderr
    for i in range(3):
        trav = cv2.imread(str(out / f"view{i}_trav.png"), cv2.IMREAD_UNCHANGED)
        conf = cv2.imread(str(out / f"view{i}_conf.png"), cv2.IMREAD_UNCHANGED)
        assert trav.shape == conf.shape == (scenes.HEIGHT, scenes.WIDTH) and trav.dtype == np.uint8
        assert trav.max() > trav.min()  # not a constant picture
