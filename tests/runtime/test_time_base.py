"""Time a person reads or types counts from the recording's first stamp; the data files keep the stamps.

The walk here starts at t = 1.7e9 s, as a converted bag's stamps do."""

import json

import pytest

from tests.support import scenes
from tests.support.cli import wvn
from wvn_plugins.report.metrics import read_metrics
from wvn_plugins.report.plots import learning_curves

EPOCH = 1.7e9
FAST = ["--set", "runtime.checkpoint_period=1000", "--quiet"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("epoch") / "recording"
    scenes.write_walk(path, length=5.0, t0=EPOCH)
    return path


@pytest.fixture(scope="module")
def run(walk, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    result = wvn("run", "offline", "--recording", walk, "--out", out, "--set", "runtime.overlays=2", *FAST)
    assert result.returncode == 0, result.stderr
    return out


def test_pictures_and_names_count_from_the_start_while_metrics_keep_the_stamps(run):
    metrics = read_metrics(run / "metrics.json")
    assert metrics.t_start == pytest.approx(EPOCH) and min(metrics.training.t) > EPOCH
    names = sorted(p.name for p in (run / "overlays").iterdir())
    assert names == ["overlay_00_front_00001.30s.png", "overlay_01_front_00003.80s.png"], names
    figure = learning_curves(metrics)
    for ax in figure.axes:
        low, high = ax.get_xlim()
        assert -1 < low and high < 10, (ax.get_title(), low, high)
        assert ax.get_xlabel() == "time since the recording's start [s]"


def test_stop_at_counts_from_the_first_stamp(walk, tmp_path):
    out = tmp_path / "out"
    result = wvn("run", "offline", "--recording", walk, "--out", out, "--stop-at", "3.5", *FAST)
    assert result.returncode == 0, result.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"]["processed"] == 36  # frames at 0.0, 0.1, ..., 3.5 s after the start
    assert metrics["training"]["steps"] > 0


def test_a_run_with_no_training_step_says_so_and_exits_1(walk, tmp_path):
    out = tmp_path / "out"
    result = wvn("run", "offline", "--recording", walk, "--out", out, "--stop-at", "0.5", *FAST)
    assert result.returncode == 1
    assert f"no training step ran, so {out}/model.pt is untrained" in result.stderr
    assert "learning.min_valid_nodes = 5" in result.stderr
    assert (out / "checkpoint.pt").is_file()  # it can still be resumed


def test_a_negative_stop_at_is_refused_before_anything_is_written(walk, tmp_path):
    result = wvn("run", "offline", "--recording", walk, "--out", tmp_path / "out", "--stop-at", "-2", *FAST)
    assert result.returncode == 2
    assert "--stop-at -2.0: expected seconds since the recording's first stamp, >= 0" in result.stderr
    assert not (tmp_path / "out").exists()
