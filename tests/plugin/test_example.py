"""examples/wvn-example-plugins, the third-party distribution docs/plugins.md points to, installs with pip
and works: `wvn plugins` lists its classes under their class names, and `wvn run` uses its subsampler, its
score and its observer. docs/plugins.md's tables of the data types hold their real fields."""

import csv
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import wvn_plugins
from tests.support import scenes
from tests.support.cli import WVN

ROOT = Path(__file__).parents[2]
EXAMPLE = ROOT / "examples" / "wvn-example-plugins"
DIST = "wvn-example-plugins"


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    """The example installed by pip into a site folder (built from a copy: setuptools writes into its source)."""
    root = tmp_path_factory.mktemp("example")
    shutil.copytree(EXAMPLE, root / "src")
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(root / "site"), str(root / "src")], check=True, capture_output=True, text=True)
    return root / "site"


def wvn(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("WVN_")}
    env.update(PYTHONPATH=str(site), WVN_LOAD_PLUGINS=DIST)
    return subprocess.run([WVN, *args], capture_output=True, text=True, env=env, timeout=300)


def test_wvn_plugins_lists_the_examples_classes_by_their_names_not_the_entry_points(site):
    done = wvn(site, "plugins", "--json")
    assert done.returncode == 0, done.stderr
    listed = json.loads(done.stdout)
    ours = {(slot, p["name"], p["version"]) for slot in ("backbone", "subsampler", "score", "inference")
            for p in listed[slot] if p["distribution"] == DIST}
    assert ours == {("subsampler", "grid", "0.1.0"), ("score", "slip", "0.1.0")}
    assert not listed["failed"] and not listed["unmatched"] and not listed["clashes"]


@pytest.mark.slow
def test_a_run_with_the_examples_subsampler_score_and_observer(site, tmp_path):
    recording = tmp_path / "walk"
    scenes.write_walk(recording, length=4.0)
    out = tmp_path / "out"
    done = wvn(site, "run", str(EXAMPLE / "example.yaml"), "--recording", str(recording), "--out", str(out),
               "--quiet", "--set", "runtime.overlays=0")
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["subsampler"] == {"name": "grid", "params": {"cells": 12}}
    assert metrics["config"]["score"]["name"] == "slip"
    assert metrics["training"]["steps"] > 10
    with open(out / "training_steps.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == metrics["training"]["steps"]
    assert [int(r["step"]) for r in rows] == list(range(1, len(rows) + 1))
    assert re.search(rf"wvn-example-plugins: {len(rows)} training steps and \d+ frames", done.stdout)
    learning = metrics["config"]["learning"]
    for row in rows:  # LOSS_KEYS as docs/plugins.md says: total = w_trav * trav + w_reco * reco
        total = learning["w_trav"] * float(row["loss_trav"]) + learning["w_reco"] * float(row["loss_reco"])
        assert float(row["loss_total"]) == pytest.approx(total, rel=1e-4, abs=1e-6)


def test_the_docs_tables_of_the_data_types_list_their_real_fields():
    text = (ROOT / "docs" / "plugins.md").read_text()
    rows = dict(re.findall(r"^\| `(\w+)` \| (`[^|]*`) \|", text, flags=re.M))
    types = ["Features", "Segments", "Prediction", "RobotState", "ScoredState", "Frame", "CameraInfo", "RobotInfo",
             "GridMap"]
    assert set(types) <= set(rows)
    for name in types:
        fields = [f.name for f in dataclasses.fields(getattr(wvn_plugins, name))]
        assert re.findall(r"`(\w+)`", rows[name]) == fields, name
    for event, hook in (("RunStartedEvent", "on_run_started"), ("FrameEvent", "on_frame_processed"),
                        ("TrainingStepEvent", "on_training_step"), ("MissionEvent", "on_mission_updated"),
                        ("NavigationStepEvent", "on_navigation_step"), ("RunSummary", "on_run_finished")):
        row = next(line for line in text.splitlines() if line.startswith(f"| `{hook}("))
        documented = re.findall(r"`(\w+)` \(", row.split(f"`{event}`", 1)[1])
        assert documented == [f.name for f in dataclasses.fields(getattr(wvn_plugins, event))], event
    assert f"`LOSS_KEYS` is `{wvn_plugins.LOSS_KEYS!r}`".replace("'", '"') in text
