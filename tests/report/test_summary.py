"""The summary a run prints and the metrics.json it reads it from, on a real replay."""

import json
import re

import pytest

from tests.support import scenes
from wvn_plugins.config import load_config
from wvn_plugins.report.metrics import read_metrics
from wvn_plugins.report.summary import summary
from wvn_plugins.runtime.replay import run_replay


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    root = tmp_path_factory.mktemp("summary")
    scenes.write_walk(root / "walk", length=5.0)
    run_replay(load_config("offline", ["runtime.overlays=0", "learning.w_trav=0.07"]), root / "walk", root / "out",
               progress=False)
    return root / "out"


def test_the_total_loss_is_printed_as_the_weighted_sum_it_is(run):
    metrics = read_metrics(run / "metrics.json")
    line = next(line for line in summary(metrics, run).splitlines() if line.startswith("loss"))
    found = re.search(r"total (\S+) = w_trav 0.07 x trav (\S+) \+ w_reco 0.5 x reco (\S+)$", line)
    assert found, line
    total, trav, reco = map(float, found.groups())
    assert total == pytest.approx(0.07 * trav + 0.5 * reco, rel=1e-3)


def test_the_threshold_count_says_what_it_counts_and_a_version_2_file_is_upgraded(run, tmp_path):
    saved = json.loads((run / "metrics.json").read_text())
    assert saved["schema_version"] == 3 and "threshold_kept" not in saved["training"]
    assert saved["training"]["threshold_unchanged_steps"] >= 0
    version2 = {k: v for k, v in saved.items() if k != "t_start"}
    training = dict(saved["training"])
    training["threshold_kept"] = training.pop("threshold_unchanged_steps") + 3
    (tmp_path / "metrics.json").write_text(json.dumps({**version2, "schema_version": 2, "training": training}))
    upgraded = read_metrics(tmp_path / "metrics.json")
    assert upgraded.training.threshold_unchanged_steps == training["threshold_kept"]
    assert upgraded.t_start is None and upgraded.start() == min(saved["mission"]["curve"]["t"][0],
                                                                 saved["training"]["t"][0])
    assert f"unchanged by {training['threshold_kept']} steps whose batches held one class only" in \
        summary(upgraded, tmp_path)
