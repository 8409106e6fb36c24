"""`wvn study` end to end: real worker processes on a recording the test writes (tests/support/scenes.py).

One study is run three times into one folder: first with two workers, while the test
kills one worker in the middle of its cell; then again (the killed cell resumes, the
broken cells fail again, the finished ones are skipped); then without the broken config
(nothing runs). Every number of the tables is recomputed here from the cells' files.
"""

import csv
import json
import os
import re
import statistics
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import psutil
import pytest
import yaml

from tests.support import scenes
import torch
from wvn_plugins.config import validate
from wvn_plugins.core.errors import ConfigError
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.runtime.replay import run_replay
from wvn_plugins.core.geometry import Pose
from wvn_plugins.runtime.study import finished_metrics, load_study, run_study, simulate_missing
from tests.support.cli import WVN

GOOD = ["slic/walk/seed0", "slic/walk/seed1", "random/walk/seed0", "random/walk/seed1"]
BROKEN = ["broken/walk/seed0", "broken/walk/seed1"]
LOSS_STEPS = [10, 40, 1000]  # the walk has 40 training steps: no column for step 1000


def study_yaml(broken: bool) -> dict:
    configs = {"slic": "offline", "random": {"extends": "offline", "subsampler": "random"}}
    if broken:  # builds, then fails in its worker: the weights file is not there
        configs["broken"] = {"extends": "offline", "backbone": {"name": "dino", "params": {"weights": "no/dino.pth"}}}
    return {"configs": configs, "seeds": [0, 1], "recordings": {"walk": "walk"}, "heldout": {"walk": "heldout"},
            "set": ["runtime.overlays=0", "runtime.eval_period=0.2", "runtime.checkpoint_period=0.3"],
            "report": {"loss_steps": LOSS_STEPS}}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("study")
    scenes.write_walk(root / "walk", length=6.0)
    for kind in ("images", "labels"):
        (root / "heldout" / kind).mkdir(parents=True)
    rng = np.random.default_rng(5)
    for i in range(4):  # views from beside the walk, looking along it
        image, classes = scenes.render(scenes.camera(), Pose.from_xyz_quat((i - 1.0, -0.4, 0), (0, 0, 0, 1)), rng)
        label = np.select([classes == scenes.GRAVEL, classes == scenes.WALL], [255, 0], 127).astype(np.uint8)
        cv2.imwrite(str(root / "heldout" / "images" / f"{i}.png"), image[..., ::-1])
        cv2.imwrite(str(root / "heldout" / "labels" / f"{i}.png"), label)
    for name, broken in (("study.yaml", True), ("study_ok.yaml", False)):
        (root / name).write_text(yaml.safe_dump(study_yaml(broken), sort_keys=False))
    return root


def wvn_study(root: Path, name: str, kill=None) -> subprocess.CompletedProcess:
    """`wvn study` on 2 workers; `kill(proc)` is polled while it runs."""
    cmd = [WVN, "study", str(root / name), "--out", str(root / "out"), "--workers", "2"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while kill is not None and proc.poll() is None and not kill(proc):
        time.sleep(0.02)
    stdout, stderr = proc.communicate(timeout=300)
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)


@pytest.fixture(scope="module")
def first(scene):
    """Kill -9 the worker of the first cell that has written a checkpoint but not finished."""
    killed = []

    def kill(proc) -> bool:
        for name in GOOD:
            folder = scene / "out" / "cells" / name
            if (folder / "checkpoint.pt").exists() and not (folder / "metrics.json").exists():
                for worker in psutil.Process(proc.pid).children():
                    if any(f.path == os.path.realpath(folder / "log.txt") for f in worker.open_files()):
                        worker.kill()
                        killed.append(name)
                        return True
        return False

    begin = time.monotonic()
    result = wvn_study(scene, "study.yaml", kill)
    assert killed, result.stdout + result.stderr
    return result, killed[0], time.monotonic() - begin


@pytest.fixture(scope="module")
def second(scene, first):
    """In this process from here on: the registry is loaded once for the remaining tests."""
    mtimes = {name: cell_mtime(scene, name) for name in GOOD if name != first[1]}
    lines = []
    result = run_study(scene / "study.yaml", out=scene / "out", workers=2, echo=lines.append)
    return result, "\n".join(lines), mtimes


@pytest.fixture(scope="module")
def third(scene, second):
    mtimes = {name: cell_mtime(scene, name) for name in GOOD}
    lines = []
    result = run_study(scene / "study_ok.yaml", out=scene / "out", workers=2, echo=lines.append)
    return result, "\n".join(lines), mtimes


def cell_mtime(root: Path, name: str) -> int:
    return (root / "out" / "cells" / name / "metrics.json").stat().st_mtime_ns


def test_a_crashing_cell_and_a_killed_worker_fail_alone(scene, first):
    result, killed, seconds = first
    print(f"first invocation: {seconds:.1f} s")
    assert result.returncode == 1, result.stderr
    lines = result.stdout.splitlines()
    assert "running 6 with 2 workers x 1 torch threads" in lines[0]
    for name in BROKEN:
        assert any(f"{name}: FAILED" in line and "weights file" in line and "does not exist" in line
                   for line in lines), result.stdout
    assert any(f"{killed}: FAILED" in line and "its worker process died (signal SIGKILL)" in line for line in lines)
    assert finished_metrics(scene / "out" / "cells" / killed) is None  # it died in the middle
    for name in set(GOOD) - {killed}:
        assert any(line.startswith("[") and f"{name}: done in" in line for line in lines), result.stdout
    with open(scene / "out" / "cells.csv") as f:
        status = {f"{r['config']}/{r['recording']}/seed{r['seed']}": r["status"] for r in csv.DictReader(f)}
    assert status == {name: "failed" if name in BROKEN or name == killed else "ok" for name in GOOD + BROKEN}


def test_second_invocation_resumes_the_killed_cell_and_skips_the_finished(scene, first, second):
    result, output, mtimes = second
    killed = first[1]
    assert (result["skipped"], result["ran"], sorted(result["failed"])) == (3, 3, BROKEN)  # broken fails again
    assert "skipped: 3 done; running 3" in output
    assert f"{killed}: resumed, done in" in output
    assert all(cell_mtime(scene, name) == mtime for name, mtime in mtimes.items())
    folder = scene / "out" / "cells" / killed
    resumed = json.loads((folder / "metrics.json").read_text())
    assert "resume" in (folder / "log.txt").read_text() and "starting afresh" not in (folder / "log.txt").read_text()
    # the same cell uninterrupted, on one torch thread as in the worker: the resumed run is that run
    cell = json.loads((folder / "cell.json").read_text())
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        whole = run_replay(validate(cell["config"], "cell.json", get_registry()), cell["recording"],
                           scene / "uninterrupted", progress=False)
    finally:
        torch.set_num_threads(threads)
    assert resumed["finished"] and resumed["frames"] == whole["frames"]
    assert resumed["training"]["loss_total"] == whole["training"]["loss_total"]
    assert resumed["evaluation"] == whole["evaluation"]


def test_third_invocation_runs_nothing(scene, third):
    result, output, mtimes = third
    assert (result["skipped"], result["ran"], result["failed"]) == (4, 0, {})
    assert "skipped: 4 done; running 0" in output and "[1/" not in output
    assert all(cell_mtime(scene, name) == mtime for name, mtime in mtimes.items())
    assert "| slic | 2/2 |" in output and "| random | 2/2 |" in output and "broken" not in output
    assert not study_workers()  # the workers started before the study loaded are gone


def study_workers() -> list[psutil.Process]:
    """This process's study workers (`python -m wvn_plugins.runtime.study THREADS`), not other tests' children."""
    found = []
    for child in psutil.Process().children(recursive=True):
        try:
            if child.cmdline()[-3:-1] == ["-m", "wvn_plugins.runtime.study"]:
                found.append(child)
        except psutil.Error:  # ended meanwhile
            pass
    return found


def test_a_pool_started_early_runs_its_workers_until_closed():
    from wvn_plugins.runtime.study import ProcessPool

    assert not study_workers()
    pool = ProcessPool(2, 1).start()
    workers = study_workers()
    assert len(workers) == 2 and all(w.cmdline()[-1] == "1" for w in workers)
    time.sleep(1.0)  # still importing, or waiting for a cell: alive either way
    assert all(w.is_running() and w.status() != psutil.STATUS_ZOMBIE for w in workers)
    pool.close()
    assert not study_workers() and not any(w.is_running() for w in workers)


def recompute(metrics: dict, predictions: dict) -> dict:
    """The definitions of docs/studies.md, written again from scratch."""
    ev, tr = metrics["evaluation"], metrics["training"]
    auroc, loss = ev["auroc"], tr["loss_total"]
    out = {"auroc": np.mean(auroc[-10:]), "accuracy": np.mean(ev["accuracy"][-10:]),
           "loss_final": np.mean(loss[-10:]), "steps": tr["steps"],
           "ms_per_frame": 1000 * metrics["throughput"]["wall_s"] / metrics["frames"]["processed"],
           "heldout_auroc": predictions["auroc"], "heldout_accuracy": predictions["accuracy"]}
    assert tr["step"] == list(range(1, len(loss) + 1))
    for s in LOSS_STEPS:
        if s <= len(loss):
            out[f"loss_{s}"] = np.mean(loss[max(0, s - 10):s])
    hits = [i for i in range(len(auroc) - 3) if min(auroc[i:i + 4]) >= 0.9]
    out["bootstrap_s"] = ev["t"][hits[0]] - 0.0 if hits else None  # the walk starts at t = 0
    return out


def test_table_numbers_equal_those_recomputed_from_each_cell(scene, third):
    cells = {}
    for name in GOOD:
        folder = scene / "out" / "cells" / name
        cells[name] = recompute(json.loads((folder / "metrics.json").read_text()),
                                json.loads((folder / "heldout" / "predictions.json").read_text()))
        assert json.loads((folder / "heldout" / "predictions.json").read_text())["images"] == 4
    keys = sorted(cells[GOOD[0]])
    assert "loss_40" in keys and "loss_1000" not in keys
    with open(scene / "out" / "cells.csv") as f:
        rows = {f"{r['config']}/{r['recording']}/seed{r['seed']}": r for r in csv.DictReader(f)}
    assert "loss_1000" not in rows[GOOD[0]]
    for name, values in cells.items():
        for key in keys:
            written = rows[name][key]
            assert (written == "") if values[key] is None else float(written) == pytest.approx(values[key], rel=1e-12)
    with open(scene / "out" / "study.csv") as f:
        table = {r["config"]: r for r in csv.DictReader(f)}
    assert set(table) == {"slic", "random"}
    for config, row in table.items():
        mine = [cells[name] for name in GOOD if name.startswith(config + "/")]
        assert row["cells"] == row["ok"] == "2"
        for key in keys:
            values = [v[key] for v in mine if v[key] is not None]
            if not values:
                assert row[f"{key}_mean"] == ""
                continue
            assert float(row[f"{key}_mean"]) == pytest.approx(statistics.fmean(values), rel=1e-12)
            if len(values) > 1:
                assert float(row[f"{key}_std"]) == pytest.approx(np.std(values, ddof=1), rel=1e-9, abs=1e-12)
        assert int(row["bootstrapped"]) == sum(v["bootstrap_s"] is not None for v in mine)
        md = (scene / "out" / "study.md").read_text()
        assert f"| {config} | 2/2 | {float(row['auroc_mean']):.3f} ± {float(row['auroc_std']):.3f} |" in md


def test_per_cell_lines_and_the_table_name_one_number_alike(scene, first, third):
    """A finished cell's line shows the table's "AUROC (last 10)", the same number as its cells.csv row;
    the held-out views' AUROC has its own name."""
    stdout = first[0].stdout
    assert "last AUROC" not in stdout
    with open(scene / "out" / "cells.csv") as f:
        rows = {f"{r['config']}/{r['recording']}/seed{r['seed']}": r for r in csv.DictReader(f)}
    shown = 0
    for line in stdout.splitlines():
        name = next((n for n in GOOD if f" {n}: done in " in line), None)
        if name is None:
            continue
        row = rows[name]
        assert f"AUROC (last 10) {float(row['auroc']):.3f}, accuracy (last 10) {float(row['accuracy']):.3f})" in line
        shown += 1
    assert shown >= 3, stdout
    md = (scene / "out" / "study.md").read_text()
    assert "| config | cells ok | AUROC (last 10) | accuracy (last 10) |" in md and "| held-out AUROC |" in md
    assert "AUROC, accuracy (last 10): mean of the last 10 evaluations against the recording's labels" in md


def test_cell_lines_give_the_time_left_and_status_lines_where_each_running_cell_is(scene):
    spec = {"configs": {"slic": "offline"}, "seeds": [0, 1], "recordings": {"walk": "walk"},
            "set": ["runtime.overlays=0", "runtime.eval_period=0.2", "runtime.checkpoint_period=1000"]}
    (scene / "eta.yaml").write_text(yaml.safe_dump(spec, sort_keys=False))
    lines = []
    result = run_study(scene / "eta.yaml", out=scene / "eta", workers=1, echo=lines.append, status_period=0.5)
    assert (result["ran"], result["failed"]) == (2, {})
    first = next(line for line in lines if line.startswith("[1/2] "))
    last = next(line for line in lines if line.startswith("[2/2] "))
    assert re.search(r"; 1 left, about (\d+ min )?\d+ s more$", first), first
    assert "left" not in last
    status = [line for line in lines if " cells ended; running: " in line]
    assert status, lines
    assert any(re.search(r"running: slic/walk/seed\d: replay: +\d+%\|.*s of recording", line) for line in status), \
        status
    assert all(line.count("slic/walk/seed") == 1 for line in status)  # one worker: one cell at a time


def test_loss_curves_picture(scene, third):
    picture = cv2.imread(str(scene / "out" / "loss_curves.png"))
    assert picture is not None and picture.shape[1] >= 600
    assert len(np.unique(picture.reshape(-1, 3), axis=0)) > 50  # lines and bands, not an empty frame


@pytest.mark.parametrize("change, words", [
    ({"seeds": [0, "one"]}, ["seeds.1", "'one'", "integers >= 0"]),
    ({"seeds": [1, 1]}, ["seeds", "[1, 1]", "seeds repeat"]),
    ({"sedes": [0]}, ["unknown key 'sedes'", "valid keys of 'the top level': configs, seeds, recordings"]),
    ({"configs": {"slic": {"extends": "offline", "learning": {"lr": "fast"}}}}, ["configs.slic", "learning.lr", "'fast'"]),
    ({"configs": {"slic": "ofline"}}, ["configs.slic", "'ofline'", "presets:"]),
    ({"configs": {"a/b": "offline"}}, ["configs: name 'a/b'", "names a folder"]),
    ({"recordings": {"walk": "nowhere"}}, ["recordings.walk = 'nowhere'", "not a folder"]),
    ({"heldout": {"walk": "walk"}}, ["heldout.walk = 'walk'", "images/ (PNG or JPEG) and labels/"]),
    ({"set": ["learning.seed=3"]}, ["set:", "learning.seed", "seeds:"]),
    ({"report": {"loss_step": [1]}}, ["unknown key 'report.loss_step'", "loss_steps"]),
])
def test_malformed_study_is_refused_before_anything_runs(scene, tmp_path, change, words):
    path = scene / f"bad-{tmp_path.name}.yaml"
    data = {**study_yaml(broken=False), **change}
    if "sedes" in change:
        data.pop("seeds")
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(ConfigError) as error:
        run_study(path, out=tmp_path / "out")
    message = str(error.value)
    assert message.startswith(f"{path}: ") and all(w in message for w in words), message
    assert not (tmp_path / "out").exists()
    assert not study_workers()  # the worker started while it loaded was stopped


def test_relative_paths_are_relative_to_the_study_file(scene):
    study = load_study(scene / "study_ok.yaml")
    assert [c.name for c in study.cells] == GOOD
    assert all(c.identity["recording"] == str((scene / "walk").resolve()) for c in study.cells)
    assert [c.identity["config"]["learning"]["seed"] for c in study.cells] == [0, 1, 0, 1]


def test_simulated_recordings_are_written_once_whole_and_bring_their_heldout_views(tmp_path):
    path = tmp_path / "sim.yaml"
    sim = {"duration": 1.0, "size": "64x48", "heldout": 1}
    path.write_text(yaml.safe_dump({"configs": {"slic": "offline"}, "recordings": {"park": {"sim": sim}}}))
    study = load_study(path, out=tmp_path / "out")
    folder = tmp_path / "out" / "recordings" / "park"
    assert study.recordings["park"] == folder and not folder.exists()  # nothing written while checking
    assert study.cells[0].heldout == str((folder / "heldout").resolve())
    simulate_missing(study, echo=lambda line: None)
    assert json.loads((folder / "sim.json").read_text())["duration"] == 1.0 and study.starts["park"] == 0.0
    assert len(list((folder / "heldout" / "images").glob("*.png"))) == 1
    assert [p.name for p in folder.parent.iterdir()] == ["park"]  # no temporary folder left
    path.write_text(yaml.safe_dump({"configs": {"slic": "offline"},
                                    "recordings": {"park": {"sim": {**sim, "seed": 2}}}}))
    with pytest.raises(ConfigError, match=r"recordings\.park\.sim = .*'seed': 2.* was simulated with .*remove it"):
        load_study(path, out=tmp_path / "out")
    path.write_text(yaml.safe_dump({"configs": {"slic": "offline"}, "recordings": {"park": {"sim": {"secs": 3}}}}))
    with pytest.raises(ConfigError, match=r"unknown key 'recordings\.park\.sim\.secs' \(.*sim\.yaml:\d+\); "
                                          r"valid keys of 'recordings\.park\.sim': seed, duration"):
        load_study(path, out=tmp_path / "out")
