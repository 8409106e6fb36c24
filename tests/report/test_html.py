"""`wvn report` (issue 21): one self-contained page of a run or a study, opened in headless Chromium (Debian's
package, `make chromium`): the test takes its screenshot and fails when the page logs errors."""

from __future__ import annotations

import html.parser
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from tests.support import browser, scenes
from wvn_plugins.cli import main as wvn
from wvn_plugins.config import load_config
from wvn_plugins.report.metrics import read_metrics
from wvn_plugins.report.study import CellResult, ReportSpec, write_tables
from wvn_plugins.runtime.predict import predict_folder
from wvn_plugins.runtime.replay import run_replay

needs_chromium = pytest.mark.skipif(browser.chromium() is None,
                                    reason=f"chromium is not installed; install it with {browser.INSTALL}")


class Page(html.parser.HTMLParser):
    """What a report's HTML refers to: every src and href, and its text."""

    def __init__(self, text: str):
        super().__init__()
        self.sources: list[str] = []
        self.text: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        self.sources += [value for key, value in attrs if key in ("src", "href") and value]

    def handle_data(self, data):
        self.text.append(data)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    scenes.write_walk(root / "rec", length=4.0)
    run_replay(load_config("offline", ["runtime.overlays=3", "runtime.checkpoint_period=1000"]), root / "rec",
               root / "run", progress=False)
    heldout = root / "heldout"
    for sub in ("images", "labels"):  # four of the walk's frames, as held-out views with their labels
        (heldout / sub).mkdir(parents=True)
        for path in sorted((root / "rec" / sub / "front").glob("*.png"))[::10]:
            shutil.copy(path, heldout / sub / path.name)
    predict_folder(root / "run" / "model.pt", heldout / "images", root / "predicted", labels=heldout / "labels",
                   progress=False)
    return root


def read_page(path: Path) -> Page:
    page = Page(path.read_text())
    assert page.sources, "a report shows pictures"
    for source in page.sources:  # self-contained: nothing is fetched, every picture decodes
        assert source.startswith("data:image/png;base64,"), source[:80]
        import base64

        Image.open(io.BytesIO(base64.b64decode(source.partition(",")[2]))).verify()
    return page


@needs_chromium
def test_a_runs_report_is_one_page_chromium_shows_without_errors(run, tmp_path, capsys):
    assert wvn(["report", str(run / "run"), "--heldout", str(run / "predicted")]) == 0
    assert "self-contained" in capsys.readouterr().out
    page = read_page(run / "run" / "report.html")
    metrics = read_metrics(run / "run" / "metrics.json")
    text = " ".join(page.text)
    assert len(page.sources) == 1 + 3  # the learning curves and the three overlays
    assert f"training steps {metrics.training.steps}" in " ".join(text.split())
    assert f"{metrics.evaluation.last10['auroc']:.3f}" in text
    heldout = json.loads((run / "predicted" / "predictions.json").read_text())
    assert f"AUROC over the labelled pixels {heldout['auroc']:.3f}" in " ".join(text.split())
    assert "name: multiscale" in text and "reprojection_range: 12" in text  # the config

    shown = browser.open_page(browser.file_url(run / "run" / "report.html"))
    assert shown.problems == [] and shown.title == "wvn replay: rec"
    (tmp_path / "report.png").write_bytes(shown.screenshot)
    picture = np.asarray(Image.open(io.BytesIO(shown.screenshot)).convert("RGB"))
    assert picture.shape[1] == 1280 and picture.shape[0] > 1500  # the whole page, not the first screen
    blue = (picture[..., 2] > 120) & (picture[..., 0] < 80)  # the overlays' traversable blue is on screen
    assert blue.mean() > 0.002


@needs_chromium
def test_the_browser_check_sees_a_page_that_logs_errors(tmp_path):
    bad = tmp_path / "bad.html"
    bad.write_text("<!DOCTYPE html><title>bad</title><img src='gone.png'><script>console.error('no data')</script>")
    problems = browser.open_page(browser.file_url(bad)).problems
    assert any("console.error: no data" in p for p in problems)
    assert any("ERR_FILE_NOT_FOUND" in p and "gone.png" in p for p in problems)


@needs_chromium
def test_a_studys_report_has_its_table_and_curves(run, tmp_path):
    metrics = read_metrics(run / "run" / "metrics.json")
    cells = [CellResult(config, "walk", seed, Path(f"cells/{config}-{seed}"), metrics, None, metrics.start())
             for config in ("offline", "paper-slic") for seed in (0, 1)]
    study = tmp_path / "study"
    write_tables(study, "walk", ["offline", "paper-slic"], cells, ReportSpec(loss_steps=[10]))
    assert wvn(["report", str(study)]) == 0
    page = read_page(study / "report.html")
    text = " ".join(" ".join(page.text).split())
    assert len(page.sources) == 1 and "AUROC (last 10)" in text and "paper-slic" in text
    assert browser.open_page(browser.file_url(study / "report.html")).problems == []


def test_a_folder_that_is_neither_a_run_nor_a_study_is_refused(tmp_path, capsys):
    assert wvn(["report", str(tmp_path)]) == 2
    assert "is neither a run's output folder (no metrics.json) nor a study's" in capsys.readouterr().err
