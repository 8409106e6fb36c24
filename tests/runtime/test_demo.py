"""`wvn demo`: a short demonstration end to end; its table says what the files it wrote say."""

import json
import re
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest

from wvn_plugins.runtime.demo import MARKER, run_demo
from wvn_plugins.core.errors import InputError
from wvn_plugins.learning.model_file import load_model
from wvn_plugins.data.sim import MUD
from tests.support.cli import WVN



def number(pattern: str, text: str) -> str:
    found = re.search(pattern, text)
    assert found, f"no line matching {pattern!r} in:\n{text}"
    return found.group(1)


@pytest.mark.slow
def test_demo_table_reports_the_numbers_in_the_files_it_wrote(tmp_path):
    out = tmp_path / "demo-output"
    out.mkdir()
    (out / MARKER).write_text("{}")  # an earlier demo's folder: replaced
    (out / "stale.txt").write_text("from the earlier demo")
    done = subprocess.run([WVN, "demo", "--out", str(out), "--duration", "8", "--seed", "1", "--quiet"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    text = done.stdout
    assert not (out / "stale.txt").exists()

    metrics = json.loads((out / "run/metrics.json").read_text())
    predicted = json.loads((out / "heldout/predictions.json").read_text())
    assert predicted["images"] == 24 and metrics["training"]["steps"] > 0
    assert float(number(r"AUROC on 24 held-out views\s+([\d.]+)", text)) == pytest.approx(predicted["auroc"], abs=5e-4)
    threshold, accuracy = re.search(r"accuracy at the self-chosen threshold \(([\d.]+)\)\s+([\d.]+)", text).groups()
    assert float(threshold) == pytest.approx(predicted["threshold"], abs=5e-4)
    assert float(accuracy) == pytest.approx(predicted["accuracy"], abs=5e-4)
    fps = float(number(r"replay speed\s+([\d.]+) frames/s", text))
    assert fps == pytest.approx(metrics["throughput"]["frames_per_s"], abs=0.05)
    assert int(number(r"replay speed.*\((\d+) frames\)", text)) == metrics["frames"]["processed"] == 80
    assert int(number(r"training steps\s+(\d+)", text)) == metrics["training"]["steps"]
    assert int(number(r"mission nodes\s+(\d+)", text)) == metrics["mission"]["nodes"]
    assert int(number(r"mission nodes.*\((\d+) with labels\)", text)) == metrics["mission"]["valid_nodes"]

    # the mud share, recomputed here from the class maps and the predicted images
    below = []
    for path in sorted((out / "recording/heldout/classes").glob("*.png")):
        mud = cv2.imread(str(path), cv2.IMREAD_UNCHANGED) == MUD
        trav = cv2.imread(str(out / "heldout" / f"{path.stem}_trav.png"), cv2.IMREAD_UNCHANGED)
        below.append(trav[mud] / 255.0 < predicted["threshold"])
    share = np.concatenate(below).mean()
    assert int(number(r"held-out mud pixels below the threshold\s+(\d+)%", text)) == round(100 * share)

    # what it says it wrote is there
    assert len(list((out / "heldout").glob("*_overlay.png"))) == 24
    assert len(list((out / "heldout").glob("*_trav.png"))) == len(list((out / "heldout").glob("*_conf.png"))) == 24
    assert (out / "run/learning_curves.png").stat().st_size > 10_000
    assert list((out / "run/overlays").glob("*.png"))
    assert load_model(out / "run/model.pt")[2]["steps"] == metrics["training"]["steps"]
    summary = json.loads((out / MARKER).read_text())
    assert summary["finished"] and summary["training_steps"] == metrics["training"]["steps"]
    for line in text.splitlines():
        if ":  " in line and "/" in line:
            for shown in re.findall(r"(/[^\s,*]+)", line):
                assert Path(shown.rstrip("/")).exists(), line


def test_demo_refuses_a_folder_that_is_not_a_demos(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not a demo's"):
        run_demo(tmp_path, duration=1.0, progress=False, echo=lambda _: None)
    assert (tmp_path / "notes.txt").read_text() == "mine" and len(list(tmp_path.iterdir())) == 1
