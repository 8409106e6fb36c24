"""A long run meets what a field recording holds, and plugins that break.

- A recording (tests/support/scenes.py) damaged on disk: a corrupt and a truncated image, a file
  that is not an image, a frame whose index row goes back in time, a corrupt label, states
  with NaN poses, a 10 s odometry gap while the camera kept going, and a clock jumping
  back. `wvn run` skips each, counts it by cause in metrics.json and in the printed
  summary, and still learns the walked gravel from the wall.
- Third-party-style plugins registered in-process that raise on the 3rd frame, return
  the wrong shape, or fail to start: reported with their name, distribution and the
  frame; the run skips or stops as `runtime.on_plugin_error` says, and stops after 20
  failures in a row.
"""

from __future__ import annotations

import csv
import io
import json
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from tests.support import scenes
from wvn_plugins import Backbone, Features, InferenceMode, Prediction, Score, Subsampler, hookimpl
from wvn_plugins.cli import main as wvn
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import PluginError
from wvn_plugins.pipeline.build import build_pipeline
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.core.files import CHECKPOINT, MODEL
from wvn_plugins.runtime.replay import Replay, run_replay
from wvn_plugins.runtime.run import MAX_CONSECUTIVE_PLUGIN_ERRORS

FAST = ["runtime.overlays=0", "runtime.checkpoint_period=1000"]


# --- a damaged recording ----------------------------------------------------------------------


def read_csv(path: Path) -> list[list[str]]:
    with path.open(newline="") as f:
        return list(csv.reader(f))


def write_csv(path: Path, rows) -> None:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerows(rows)
    path.write_text(buffer.getvalue())


GAP_AT, GAP = 6.0, 10.0  # odometry stops at t = 6 s for 10 s; the robot stands, the camera goes on
NAN_POSE = (2.0, 2.6)  # states with NaN positions: frames in there have no pose
BACK_AT, BACK_ROWS = 18.0, 25  # after t = 18 s the clock jumps back 1 s for 25 states


def damage(path: Path) -> dict:
    """Damage a 12 m walk written by tests/support/scenes.py; returns what each damage should cost."""
    states_path = path / "states.csv"
    images, labels = path / "images" / "front", path / "labels" / "front"
    states, index, label_index = read_csv(states_path), read_csv(images / "index.csv"), read_csv(labels / "index.csv")
    by_t = {round(float(r[0]), 3): r for r in index[1:]}
    label_of = {round(float(r[0]), 3): r for r in label_index[1:]}

    def shift(rows):  # everything after the gap happens GAP seconds later
        for r in rows[1:]:
            if float(r[0]) > GAP_AT + 1e-9:
                r[0] = repr(float(r[0]) + GAP)

    for rows in (states, index, label_index):
        shift(rows)
    # the camera keeps running through the odometry gap: copies of the view where the robot stands
    still = by_t[GAP_AT][1]
    gap_rows = []
    for k in range(1, int(GAP * 10)):
        name = f"gap_{k:03d}.png"
        (images / name).write_bytes((images / still).read_bytes())
        gap_rows.append([repr(GAP_AT + k / 10), name])
    cut = next(i for i, r in enumerate(index) if i and float(r[0]) > GAP_AT + 1e-9)
    index[cut:cut] = gap_rows

    bad_state_rows = 0
    for r in states[1:]:
        if NAN_POSE[0] - 1e-9 <= float(r[0]) < NAN_POSE[1] - 1e-9:
            r[1] = "nan"
            bad_state_rows += 1
    no_pose = sum(NAN_POSE[0] - 1e-9 <= t < NAN_POSE[1] - 1e-9 for t in by_t) + len(gap_rows)
    # a clock reset: 25 states replay the times (and poses) of the second before
    back_at = next(i for i, r in enumerate(states) if i and float(r[0]) >= BACK_AT)
    replayed = [list(r) for r in states[back_at - 50: back_at - 50 + BACK_ROWS]]
    states[back_at:back_at] = replayed

    # frames: corrupt bytes, cut short, not an image, a row going back in time; a corrupt label
    corrupt, truncated, text, backwards = (by_t[t][1] for t in (1.0, 3.0, 4.0, 5.0))
    data = bytearray((images / corrupt).read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = bytes(64)
    (images / corrupt).write_bytes(bytes(data))
    (images / truncated).write_bytes((images / truncated).read_bytes()[:300])
    (images / text).write_text("camera driver: buffer overrun\n")
    back_row = next(r for r in index if r[1] == backwards)
    back_row[0] = repr(4.45)  # earlier than the row before it (4.9 s)
    label_file = label_of[7.0][1]
    (labels / label_file).write_bytes((labels / label_file).read_bytes()[:100])

    write_csv(states_path, states)
    write_csv(images / "index.csv", index)
    write_csv(labels / "index.csv", label_index)
    return {
        "corrupt_image": 2, "bad_frame_row": 2, "bad_label_row": 2, "bad_state_row": bad_state_rows,
        "no_pose": no_pose, "state_time_backwards": BACK_ROWS, "corrupt_label": 1,
        "frames_in_index": len(index) - 1 - 2,  # rows the lenient reader keeps
        "files": {"corrupt": corrupt, "truncated": truncated, "text": text, "backwards": backwards,
                  "label": label_file},
    }


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    path = tmp_path_factory.mktemp("damaged") / "recording"
    scenes.write_walk(path, length=12.0)
    return path, damage(path)


@pytest.fixture(scope="module")
def damaged_run(damaged, tmp_path_factory):
    """`wvn run` on the damaged recording, through the command line's own entry point."""
    path, expected = damaged
    out = tmp_path_factory.mktemp("damaged_run")
    capture = io.StringIO()
    import contextlib

    with contextlib.redirect_stdout(capture):
        code = wvn(["run", "offline", "--recording", str(path), "--out", str(out), "--quiet",
                    "--set", "runtime.eval_period=0.01", *[x for s in FAST for x in ("--set", s)]])
    return out, code, capture.getvalue(), json.loads((out / "metrics.json").read_text())


def test_each_damage_is_skipped_and_counted_by_cause(damaged, damaged_run):
    _, expected = damaged
    out, code, printed, metrics = damaged_run
    assert code == 0 and metrics["finished"]
    skipped = metrics["skipped"]
    for cause in ("corrupt_image", "bad_frame_row", "bad_label_row", "bad_state_row", "no_pose",
                  "state_time_backwards", "corrupt_label"):
        assert skipped.get(cause) == expected[cause], (cause, skipped)
    assert set(skipped) == {c for c in expected if c not in ("files", "frames_in_index")}, skipped
    frames = metrics["frames"]
    # every frame the index keeps is either decoded (seen) or counted as corrupt
    assert frames["seen"] + skipped["corrupt_image"] == expected["frames_in_index"]
    assert frames["processed"] == frames["seen"] - skipped["no_pose"]


def test_each_skip_says_which_file_line_or_time(damaged, damaged_run):
    path, expected = damaged
    details = damaged_run[3]["skip_details"]
    files = expected["files"]
    corrupt = " ".join(details["corrupt_image"])
    assert files["corrupt"] in corrupt and files["truncated"] in corrupt and "does not decode" in corrupt
    rows = " ".join(details["bad_frame_row"])
    assert files["text"] in rows and "not a readable image" in rows
    assert "index.csv line" in rows and "earlier than the previous row" in rows
    assert all("labels/front/index.csv line" in d and "no frame at that time" in d for d in details["bad_label_row"])
    assert files["label"] in " ".join(details["corrupt_label"])
    assert all("states.csv line" in d and "column 'x'" in d for d in details["bad_state_row"])
    assert len(details["bad_state_row"]) == 20  # at most 20 messages per cause; the count has them all
    no_pose = " ".join(details["no_pose"])
    assert "gap_001.png" in no_pose and "no odometry" in no_pose
    assert all("states.csv" in d and "before the previous state" in d for d in details["state_time_backwards"])


def test_the_printed_summary_lists_every_skip(damaged, damaged_run):
    _, expected = damaged
    printed = damaged_run[2]
    line = next(text for text in printed.splitlines() if text.startswith("finished:"))
    for cause in ("corrupt_image", "bad_frame_row", "bad_label_row", "bad_state_row", "no_pose",
                  "state_time_backwards", "corrupt_label"):
        assert f"{expected[cause]} {cause}" in line, (cause, line)


def test_what_is_left_still_teaches_gravel_from_wall(damaged_run):
    out = damaged_run[0]
    config, model, _ = load_model(out / MODEL)
    pipeline = build_pipeline(config)
    image, classes = scenes.render(scenes.camera(), scenes.Pose.from_xyz_quat((-1.0, -0.3, 0), (0, 0, 0, 1)),
                                   np.random.default_rng(7))
    prediction = pipeline.predict(model, pipeline.extractor(image), image.shape[:2])
    pipeline.close()
    trav, threshold = prediction.traversability, float(model.threshold)
    assert np.median(trav[classes == scenes.GRAVEL]) > threshold > np.median(trav[classes == scenes.WALL])
    assert damaged_run[3]["evaluation"]["auroc"][-1] > 0.9


# --- plugins that break -----------------------------------------------------------------------

DIST, VERSION = "acme-wvn-faults", "0.3.1"


class Calls:
    """Counts calls per plugin name across instances (the replay builds its own) and says when to fail."""

    n: dict[str, int] = {}
    fail_when: dict = {}  # name -> predicate on the call number (1-based)

    @classmethod
    def tick(cls, name: str) -> bool:
        cls.n[name] = cls.n.get(name, 0) + 1
        return cls.fail_when.get(name, lambda k: False)(cls.n[name])


def colour_features(image) -> Features:
    x = torch.from_numpy(image[::8, ::8].astype(np.float32) / 255).permute(2, 0, 1).contiguous()
    return Features(dense=x, stride=8.0)


def grid(image) -> torch.Tensor:
    h, w = image.shape[:2]
    return (torch.arange(h)[:, None] * 4 // h) * 4 + torch.arange(w)[None, :] * 4 // w


class FlakyBackbone(Backbone):
    """Colour features on an 8-pixel grid; raises when told to."""

    name = "acme_flaky"
    dim = 3

    def extract(self, image):
        if Calls.tick(self.name):
            raise RuntimeError("CUDA error: an illegal memory access was encountered")
        return colour_features(image)


class WrongDimBackbone(Backbone):
    """Declares E = 3; returns 4 channels when told to."""

    name = "acme_wrong_dim"
    dim = 3

    def extract(self, image):
        features = colour_features(image)
        if Calls.tick(self.name):
            features.dense = torch.cat([features.dense, features.dense[:1]])
        return features


class ShortSubsampler(Subsampler):
    """A 4 x 4 grid of cells; one row short when told to."""

    name = "acme_short"
    needs_features = False

    def segment(self, image, features):
        labels = grid(image)
        return labels[:-1] if Calls.tick(self.name) else labels


class RaisingSubsampler(Subsampler):
    """A 4 x 4 grid; raises (in the worker thread beside the backbone) when told to."""

    name = "acme_raising"
    needs_features = False

    def segment(self, image, features):
        if Calls.tick(self.name):
            raise ValueError("superpixel count must be positive")
        return grid(image)


class TinyInference(InferenceMode):
    """Maps half the size asked for, when told to."""

    name = "acme_tiny"

    def predict(self, model, features, segments, size):
        h, w = (size[0] // 2, size[1] // 2) if Calls.tick(self.name) else size
        return Prediction(np.zeros((h, w), np.float32), np.zeros((h, w), np.float32))


class FlakyScore(Score):
    """tau = 1 for every state with a pose; raises when told to."""

    name = "acme_flaky_score"

    def update(self, state):
        if Calls.tick(self.name):
            raise ZeroDivisionError("float division by zero")
        from wvn_plugins.core.types import ScoredState

        return [ScoredState(state.t, state.T_world_base, 1.0)] if state.T_world_base is not None else []


class BrokenAtStart(Backbone):
    """Fails in its constructor."""

    name = "acme_broken_start"
    dim = 3

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        raise OSError("libcuda.so.1: cannot open shared object file")


PLUGINS = {"backbone": [FlakyBackbone, WrongDimBackbone, BrokenAtStart], "subsampler": [ShortSubsampler, RaisingSubsampler],
           "inference": [TinyInference], "score": [FlakyScore]}


@pytest.fixture(scope="module")
def acme():
    """A third-party plugin module registered in the process-wide registry, removed afterwards."""
    module = types.ModuleType("acme_wvn_faults")
    module.register_backbones = hookimpl(lambda register: [register(c) for c in PLUGINS["backbone"]])
    module.register_subsamplers = hookimpl(lambda register: [register(c) for c in PLUGINS["subsampler"]])
    module.register_inference_modes = hookimpl(lambda register: [register(c) for c in PLUGINS["inference"]])
    module.register_scores = hookimpl(lambda register: [register(c) for c in PLUGINS["score"]])
    registry = get_registry()
    registry.add(module, DIST, VERSION)
    assert not registry.failures or all(f.distribution != DIST for f in registry.failures)
    yield registry
    registry.manager.unregister(module)
    for slot, classes in PLUGINS.items():
        for cls in classes:
            registry.plugins[slot].pop(cls.name, None)


@pytest.fixture
def calls():
    Calls.n, Calls.fail_when = {}, {}
    yield Calls


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=2.5)  # 26 frames: enough for 20 failures in a row after 2 good ones
    return path


def config_with(**slots):
    overrides = [f"{slot}.name={name}" for slot, name in slots.items()]
    params = [f"{slot}.params={{}}" for slot in slots]
    return load_config("offline", [*overrides, *params, *FAST])


def at_time(message: str) -> float:
    """The time a skip message names: "... at t = 0.19999999999999998 s: ..."."""
    import re

    return float(re.search(r" at t = ([-0-9.e]+) s", message).group(1))


def frame_file(walk: Path, k: int) -> str:
    return read_csv(walk / "images" / "front" / "index.csv")[k][1]


def test_a_plugin_raising_on_a_frame_is_skipped_and_named_with_its_distribution_and_frame(acme, calls, walk, tmp_path):
    calls.fail_when["acme_flaky"] = lambda k: k == 3
    metrics = run_replay(config_with(backbone="acme_flaky"), walk, tmp_path, progress=False)
    assert metrics["finished"] and metrics["skipped"] == {"plugin_error": 1}
    assert metrics["frames"]["processed"] == metrics["frames"]["seen"] - 1
    (message,) = metrics["skip_details"]["plugin_error"]
    assert f"backbone 'acme_flaky' (distribution '{DIST}' {VERSION})" in message
    assert frame_file(walk, 3) in message and at_time(message) == pytest.approx(0.2)  # the 3rd frame
    assert "RuntimeError: CUDA error" in message


def test_stop_policy_stops_at_the_failing_frame_and_keeps_what_was_learned(acme, calls, walk, tmp_path):
    calls.fail_when["acme_flaky"] = lambda k: k == 3
    config = load_config("offline", ["backbone.name=acme_flaky", "backbone.params={}", "runtime.on_plugin_error=stop",
                                     *FAST])
    with pytest.raises(PluginError) as info:
        run_replay(config, walk, tmp_path, progress=False)
    message = str(info.value)
    assert "runtime.on_plugin_error is 'stop'" in message and frame_file(walk, 3) in message
    assert f"backbone 'acme_flaky' (distribution '{DIST}' {VERSION})" in message
    assert str(tmp_path) in message and "--resume" in message
    # what the message promises is there: a checkpoint to resume from, a model and the metrics
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["frames"]["processed"] == 2 and not metrics["finished"]
    assert metrics["skipped"] == {"plugin_error": 1}
    assert (tmp_path / MODEL).is_file() and (tmp_path / CHECKPOINT).is_file()
    calls.fail_when.clear()  # the plugin is fixed: the run goes on from where it stopped
    resumed = Replay.resume(tmp_path, progress=False).run()
    assert resumed["finished"] and resumed["frames"]["processed"] == resumed["frames"]["seen"] - 1


def test_twenty_failures_in_a_row_stop_the_run(acme, calls, walk, tmp_path):
    calls.fail_when["acme_flaky"] = lambda k: k >= 3
    with pytest.raises(PluginError, match=f"{MAX_CONSECUTIVE_PLUGIN_ERRORS} frames in a row failed") as info:
        run_replay(config_with(backbone="acme_flaky"), walk, tmp_path, progress=False)
    assert f"distribution '{DIST}'" in str(info.value)
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["skipped"] == {"plugin_error": MAX_CONSECUTIVE_PLUGIN_ERRORS}
    assert metrics["frames"]["processed"] == 2


def test_failures_that_are_not_in_a_row_never_stop_a_skip_run(acme, calls, walk, tmp_path):
    calls.fail_when["acme_flaky"] = lambda k: k >= 3 and k % 2 == 1  # every other frame: never two in a row
    metrics = run_replay(config_with(backbone="acme_flaky"), walk, tmp_path, progress=False)
    seen = metrics["frames"]["seen"]
    assert metrics["finished"] and metrics["skipped"]["plugin_error"] == (seen - 1) // 2 > MAX_CONSECUTIVE_PLUGIN_ERRORS / 2


@pytest.mark.parametrize("slot, name, expected", [
    ("backbone", "acme_wrong_dim", "returned dense features as a torch.float32 tensor of shape [4, 28, 28]; "
                                   "expected Features with dense float32 3 x h x w"),
    ("subsampler", "acme_short", "returned a torch.int64 tensor of shape [223, 224]; "
                                 "expected an int64 tensor of shape [224, 224]"),
    ("subsampler", "acme_raising", "raised ValueError: superpixel count must be positive"),
    ("inference", "acme_tiny", "returned traversability of shape [48, 64] and dtype float32; "
                               "expected a Prediction with float32 traversability and confidence arrays of shape [96, 128]"),
])
def test_wrong_shapes_are_caught_at_the_plugin_boundary(acme, calls, walk, tmp_path, slot, name, expected):
    calls.fail_when[name] = lambda k: k == 3
    metrics = run_replay(config_with(**{slot: name}), walk, tmp_path, progress=False)
    details = metrics["skip_details"]["plugin_error"]
    assert f"{slot} '{name}' (distribution '{DIST}' {VERSION})" in details[0]
    assert expected in details[0], details[0]
    assert frame_file(walk, 3) in details[0]


def test_a_score_raising_on_a_state_is_named_with_the_state(acme, calls, walk, tmp_path):
    calls.fail_when["acme_flaky_score"] = lambda k: k == 3
    metrics = run_replay(config_with(score="acme_flaky_score"), walk, tmp_path, progress=False)
    assert metrics["finished"] and metrics["skipped"] == {"plugin_error": 1}
    (message,) = metrics["skip_details"]["plugin_error"]
    assert f"score 'acme_flaky_score' (distribution '{DIST}' {VERSION})" in message
    assert "states.csv" in message and at_time(message) == pytest.approx(0.04) and "ZeroDivisionError" in message
    assert metrics["mission"]["valid_nodes"] > 0  # the other states still label the mission


def test_a_plugin_that_fails_to_start_is_named_before_the_run(acme, calls, walk, tmp_path):
    with pytest.raises(PluginError) as info:
        run_replay(config_with(backbone="acme_broken_start"), walk, tmp_path, progress=False)
    message = str(info.value)
    assert f"backbone 'acme_broken_start' (distribution '{DIST}' {VERSION}) failed to start" in message
    assert "OSError: libcuda.so.1" in message
    assert not (tmp_path / CHECKPOINT).exists()


def test_an_observer_that_raises_is_counted_and_named(acme, calls, walk, tmp_path):
    class Dashboard:
        def __init__(self):
            self.frames = 0

        @hookimpl
        def on_frame_processed(self, event):
            self.frames += 1
            if self.frames == 3:
                raise ConnectionError("dashboard went away")

    dashboard = Dashboard()
    acme.add(dashboard, "acme-dashboard", "2.0", name="acme-dashboard:live")
    try:
        metrics = run_replay(load_config("offline", FAST), walk, tmp_path, progress=False)
    finally:
        acme.manager.unregister(dashboard)
    assert metrics["finished"] and metrics["skipped"] == {"observer_error": 1}
    assert dashboard.frames == metrics["frames"]["processed"]
    (message,) = metrics["skip_details"]["observer_error"]
    assert "acme-dashboard" in message and "ConnectionError: dashboard went away" in message
