"""Pictures that explain themselves: an overlay carries a colour bar of traversability with the threshold
marked, one of confidence and a key of the ground truth; `wvn predict` writes a coloured companion of
each traversability image; the learning curves of a live run do not claim its recording has no labels."""

import subprocess

import cv2
import numpy as np
import pytest

from tests.support import scenes
from wvn_plugins.report.metrics import read_metrics
from wvn_plugins.report.plots import LABEL_KEY, OverlayWriter, colorize, learning_curves, overlay_figure, save_overlay
from tests.support.cli import WVN

H, W = 60, 80


def maps():
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    trav = np.tile(np.linspace(0, 1, W, dtype=np.float32), (H, 1))
    conf = np.tile(np.linspace(0, 1, H, dtype=np.float32)[:, None], (1, W))
    label = np.full((H, W), 127, np.uint8)
    label[:20], label[40:] = 0, 255
    return image, trav, conf, label


def texts(figure) -> list[str]:
    return [t.get_text() for ax in figure.axes for t in [*ax.get_xticklabels(), *ax.texts, ax.title]] + \
        [t.get_text() for ax in figure.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def test_overlay_has_colour_bars_with_the_threshold_and_a_ground_truth_key(tmp_path):
    image, trav, conf, label = maps()
    figure = overlay_figure(image, trav, conf, 0.32, title="frame", label=label)
    words = texts(figure)
    assert "threshold 0.32" in words and "0 (novel)" in words and "1 (familiar)" in words
    assert {"traversable (255)", "untraversable (0)", "ignored (other)"} <= set(words)
    truth = next(ax for ax in figure.axes if ax.get_title() == "ground truth").get_images()[0].get_array()
    for rows, (_, colour) in zip((slice(40, None), slice(0, 20), slice(20, 40)), LABEL_KEY):
        assert (np.asarray(truth[rows]) == colour).all()
    without = texts(overlay_figure(image, trav, conf, 0.6))
    assert "threshold 0.60" in without and "traversable (255)" not in without
    save_overlay(tmp_path / "o.png", image, trav, conf, 0.32, label=label)
    assert cv2.imread(str(tmp_path / "o.png")) is not None


def test_the_overlay_writer_draws_the_picture_save_overlay_draws(tmp_path):
    """Many images of one threshold are drawn over one laid-out background: the same picture, image after
    image, nothing of the previous one left behind."""
    image, trav, conf, label = maps()
    other = (255 - image, trav[:, ::-1].copy(), conf[::-1].copy(), label[::-1].copy())
    writer = OverlayWriter(0.32)
    try:
        for labelled in (True, False):
            writer.write(tmp_path / "first.png", image, trav, conf, "first.png", label if labelled else None)
            writer.write(tmp_path / "w.png", *other[:3], "second.png", other[3] if labelled else None)
            save_overlay(tmp_path / "s.png", *other[:3], 0.32, "second.png", other[3] if labelled else None)
            fast, slow = (cv2.imread(str(tmp_path / n)).astype(int) for n in ("w.png", "s.png"))
            assert fast.shape == slow.shape
            assert np.abs(fast - slow).mean() < 3, labelled  # resampling and antialiasing differ a little
            first = cv2.imread(str(tmp_path / "first.png")).astype(int)
            assert np.abs(first - slow).mean() > 3 * np.abs(fast - slow).mean()  # it does show the new image
    finally:
        writer.close()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("pictures")
    scenes.write_walk(root / "walk", length=4.0)
    done = subprocess.run([WVN, "run", "offline", "--recording", str(root / "walk"), "--out", str(root / "run"),
                           "--set", "runtime.overlays=0", "--quiet"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return root


def test_predict_writes_a_coloured_companion_of_each_traversability_image(run, tmp_path):
    images = run / "walk" / "images" / "front"
    out = tmp_path / "pred"
    done = subprocess.run([WVN, "predict", "--model", str(run / "run" / "model.pt"), "--images", str(images),
                           "--out", str(out), "--overlays", "--quiet"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    threshold = float(__import__("json").loads((out / "predictions.json").read_text())["threshold"])
    stems = sorted(p.stem for p in images.glob("*.png"))
    assert sorted(p.name for p in out.glob("*_trav_color.png")) == sorted(f"{s}_trav_color.png" for s in stems)
    trav = cv2.imread(str(out / f"{stems[0]}_trav.png"), cv2.IMREAD_UNCHANGED).astype(np.float32) / 255
    color = cv2.imread(str(out / f"{stems[0]}_trav_color.png"))[..., ::-1]
    assert color.shape == (*trav.shape, 3)
    overlays = sorted(out.glob("*_overlay.png"))
    assert len(overlays) == len(stems) and all(cv2.imread(str(p)).shape == (396, 1056, 3) for p in overlays)
    # the same colours as the overlays (up to the 8-bit rounding of _trav.png)
    assert np.abs(color.astype(int) - colorize(trav, threshold).astype(int)).mean() < 4


def test_live_curves_say_live_does_not_score_against_labels(run):
    replay = read_metrics(run / "run" / "metrics.json")
    assert "against ground-truth labels" in [ax.get_title() for ax in learning_curves(replay).axes]
    live = replay.model_copy(update={"runtime": "live", "evaluation": None})
    titles = [ax.get_title() for ax in learning_curves(live).axes]
    assert "live does not score against labels (wvn run, wvn predict --labels do)" in titles
    assert "no labels in this recording" not in titles
    assert all(ax.get_xlabel() == "time since the source's first stamp [s]" for ax in learning_curves(live).axes)
