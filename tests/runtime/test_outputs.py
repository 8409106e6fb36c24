"""Output folders: a run or a prediction never mixes its files with an earlier one's, `--overwrite`
replaces an earlier run's, and a run that cannot start leaves no folder behind."""

import json

import cv2
import numpy as np
import pytest

from tests.support import scenes
from tests.support.cli import wvn

FAST = ["--set", "runtime.checkpoint_period=1000", "--quiet"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=4.0)
    return path


@pytest.fixture(scope="module")
def old_run(walk, tmp_path_factory):
    """A finished run with overlays: what a careless second run would have written beside."""
    out = tmp_path_factory.mktemp("old") / "run"
    result = wvn("run", "offline", "--recording", walk, "--out", out, "--set", "runtime.overlays=2", *FAST)
    assert result.returncode == 0, result.stderr
    assert len(list((out / "overlays").iterdir())) == 2
    return out


def test_run_into_an_earlier_runs_folder_is_refused_and_changes_nothing(walk, old_run):
    before = {p: p.stat().st_mtime_ns for p in old_run.rglob("*")}
    result = wvn("run", "offline", "--recording", walk, "--out", old_run, *FAST)
    assert result.returncode == 2
    assert f"--out '{old_run}' already holds files (checkpoint.pt, learning_curves.png, metrics.json" in result.stderr
    assert "--overwrite" in result.stderr and "Traceback" not in result.stderr
    assert {p: p.stat().st_mtime_ns for p in old_run.rglob("*")} == before


def test_overwrite_replaces_the_earlier_run_without_leaving_its_files(walk, old_run, tmp_path):
    out = tmp_path / "run"
    for path in old_run.rglob("*"):  # a copy: the fixture's folder stays for the other tests
        target = out / path.relative_to(old_run)
        target.mkdir(parents=True) if path.is_dir() else target.write_bytes(path.read_bytes())
    result = wvn("run", "offline", "--recording", walk, "--out", out, "--overwrite", "--set", "runtime.overlays=1",
                 *FAST)
    assert result.returncode == 0, result.stderr
    assert len(list((out / "overlays").iterdir())) == 1  # the earlier run's two are gone
    assert json.loads((out / "metrics.json").read_text())["config"]["runtime"]["overlays"] == 1


def test_overwrite_never_empties_a_folder_no_run_wrote(walk, tmp_path):
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "chapter1.tex").write_text("keep me")
    result = wvn("run", "offline", "--recording", walk, "--out", out, "--overwrite", *FAST)
    assert result.returncode == 2
    assert "holds files that no wvn run wrote" in result.stderr
    assert [p.name for p in out.iterdir()] == ["chapter1.tex"]


def test_a_run_that_cannot_start_leaves_no_folder(tmp_path):
    out = tmp_path / "new" / "run"
    result = wvn("run", "offline", "--recording", tmp_path / "no-such-recording", "--out", out, *FAST)
    assert result.returncode == 2 and "no-such-recording" in result.stderr
    assert not (tmp_path / "new").exists()


def test_resume_still_continues_in_its_own_folder(walk, tmp_path):
    out = tmp_path / "run"
    assert wvn("run", "offline", "--recording", walk, "--out", out, "--stop-at", "3", *FAST).returncode == 0
    result = wvn("run", "--resume", out, "--quiet")
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "metrics.json").read_text())["finished"] is True


def test_predict_refuses_a_folder_with_files_and_overwrite_replaces_an_earlier_prediction(old_run, tmp_path):
    images = tmp_path / "images"
    images.mkdir()
    image, _ = scenes.render(scenes.camera(), scenes.Pose.from_xyz_quat((1, 0, 0), (0, 0, 0, 1)),
                             np.random.default_rng(0))
    cv2.imwrite(str(images / "a.png"), image[..., ::-1])
    out = tmp_path / "pred"
    args = ("predict", "--model", old_run / "model.pt", "--images", images, "--out", out, "--quiet")
    assert wvn(*args).returncode == 0
    (out / "old_trav.png").write_bytes((out / "a_trav.png").read_bytes())  # an earlier image's prediction
    refused = wvn(*args)
    assert refused.returncode == 2 and f"--out '{out}' already holds files" in refused.stderr
    replaced = wvn(*args, "--overwrite")
    assert replaced.returncode == 0, replaced.stderr
    assert sorted(p.name for p in out.iterdir()) == ["a_conf.png", "a_trav.png", "a_trav_color.png", "predictions.json"]
    missing = tmp_path / "never" / "pred"
    failed = wvn("predict", "--model", tmp_path / "no-model.pt", "--images", images, "--out", missing)
    assert failed.returncode == 2 and not (tmp_path / "never").exists()
