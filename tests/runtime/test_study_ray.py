"""`wvn study --backend ray` on a local 2-CPU Ray instance the test starts itself (`ray start --head --block`,
ended by its pid): the cells run as Ray tasks, a worker killed with -9 has its cell retried (it resumes), a
failing cell fails alone with its error in its log, and the tables are those of the process backend."""

import csv
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import torch
import yaml

from tests.support import scenes
from tests.support.waiting import wait_for
from wvn_plugins.config import load_config
from wvn_plugins.runtime.replay import run_replay
from wvn_plugins.runtime.study import finished_metrics
from tests.support.cli import WVN

pytest.importorskip("ray")  # in the test extra; a user's install may leave it out

RAY = str(Path(sys.executable).with_name("ray"))
# Ray's token authentication turns itself on where ~/.ray/auth_token exists (any local ray.init() writes
# one); this cluster and its driver go without, whatever earlier runs on the machine left there
ENV = {**os.environ, "RAY_AUTH_MODE": "disabled"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    """A Ray head of 2 CPUs in the foreground (--block): SIGTERM to its pid ends it and what it started."""
    port = free_port()
    temp = tempfile.mkdtemp(prefix="wvnray", dir="/tmp")  # short: Ray's socket paths must fit 107 bytes
    head = subprocess.Popen([RAY, "start", "--head", "--block", "--num-cpus=2", "--num-gpus=0", f"--port={port}",
                             f"--temp-dir={temp}", "--include-dashboard=false", "--disable-usage-stats"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=ENV)
    try:
        def up():
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return True
            except OSError:
                assert head.poll() is None, "ray start --head exited"
                return False
        wait_for(up, 60, "the Ray head")
        yield f"127.0.0.1:{port}"
    finally:
        head.terminate()
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
        shutil.rmtree(temp, ignore_errors=True)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("raystudy")
    scenes.write_walk(root / "walk", length=5.0)
    study = {"configs": {"slic": "offline",
                         "broken": {"extends": "offline", "backbone": {"name": "dino", "params": {"weights": "no.pth"}}}},
             "seeds": [0, 1], "recordings": {"walk": "walk"},
             "set": ["runtime.overlays=0", "runtime.eval_period=0.5", "runtime.checkpoint_period=0.3"]}
    (root / "study.yaml").write_text(yaml.safe_dump(study, sort_keys=False))
    return root


def test_a_study_runs_as_ray_tasks_retrying_a_killed_worker(cluster, scene):
    out = scene / "out"
    cmd = [WVN, "study", str(scene / "study.yaml"), "--out", str(out), "--backend", "ray", "--address", cluster]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    log = out / "cells" / "slic" / "walk" / "seed0" / "log.txt"
    killed = []

    def kill_mid_cell():  # the Ray worker running slic/seed0, once it has a checkpoint and is not finished
        text = log.read_text() if log.is_file() else ""
        pids = re.findall(r"Ray task on .*, pid (\d+)", text)
        if pids and (log.parent / "checkpoint.pt").is_file() and finished_metrics(log.parent) is None:
            os.kill(int(pids[-1]), signal.SIGKILL)
            killed.append(int(pids[-1]))
            return True
        assert proc.poll() is None, proc.communicate()
        return False

    wait_for(kill_mid_cell, 240, "slic/walk/seed0 to checkpoint")
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 1, stderr
    lines = stdout.splitlines()
    assert "with Ray at " + cluster in lines[0]
    # the killed cell was retried by Ray in a fresh worker, continued from its checkpoint and finished
    assert len(re.findall(r"Ray task on", log.read_text())) == 2
    done = [line for line in lines if re.match(r"\[\d/4\] slic/walk/seed\d: done in", line)]
    assert len(done) == 2, stdout
    failed = [line for line in lines if line.startswith("FAILED broken/walk/seed")]
    assert len(failed) == 2 and all("no.pth" in line and "exit status 2" in line for line in failed)
    broken_log = (out / "cells" / "broken" / "walk" / "seed0" / "log.txt").read_text()
    assert "error:" in broken_log and "no.pth" in broken_log
    # the tables and the picture of the process backend, from the cells' folders
    rows = list(csv.DictReader((out / "cells.csv").open()))
    assert {(r["config"], r["seed"]) for r in rows} == {("slic", "0"), ("slic", "1"), ("broken", "0"), ("broken", "1")}
    for row in rows:
        metrics = finished_metrics(out / row["folder"])
        assert (metrics is not None) == (row["config"] == "slic")
        if metrics is not None:
            assert float(row["steps"]) == metrics.training.steps > 0
    assert (out / "study.md").is_file() and (out / "loss_curves.png").stat().st_size > 10_000
    assert list((out / "feature-cache").glob("*/*.bin"))  # the cells shared the study's feature cache
    # the feature pre-pass ran first as Ray tasks, a job per cell the 2-CPU cluster runs at once; the broken
    # config's jobs failed alone, leaving its frames to its cells
    assert "feature pre-pass: 2 groups of cells with the same features, 4 jobs, each a share of the frames" in lines
    jobs = [line for line in lines if line.startswith("[pre-pass ")]
    assert len(jobs) == 4 and lines.index(jobs[-1]) < min(lines.index(line) for line in done), stdout
    assert sum("pre-pass broken/walk part" in line and "FAILED" in line for line in jobs) == 2
    assert sum(re.search(r"pre-pass part \d/2: \d+ frames of .* entries stored", line) is not None
               for line in jobs) == 2


def test_an_address_nobody_answers_is_one_line_and_exit_status_2(scene):
    address = f"127.0.0.1:{free_port()}"
    result = subprocess.run([WVN, "study", str(scene / "study.yaml"), "--out", str(scene / "nowhere"), "--backend",
                             "ray", "--address", address], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and f"--address {address}" in result.stderr and "ray start --head" in result.stderr
    assert not (scene / "nowhere").exists()
    started = time.monotonic()
    wrong = subprocess.run([WVN, "study", str(scene / "study.yaml"), "--address", address], capture_output=True,
                           text=True, timeout=60)
    assert wrong.returncode == 2 and "--backend ray" in wrong.stderr and time.monotonic() - started < 60


def test_recordings_shipped_with_the_tasks(cluster, tmp_path):
    """--ship-recordings: each task runs on the node's unpacked copy of its recording, which Ray's object store
    brought (the cell's identity still names the driver's folder); the model is the one of a plain replay."""
    scenes.write_walk(tmp_path / "walk", length=3.0)
    study = {"configs": {"slic": "offline"}, "seeds": [0, 1], "recordings": {"walk": "walk"},
             "set": ["runtime.overlays=0"]}
    (tmp_path / "study.yaml").write_text(yaml.safe_dump(study))
    out = tmp_path / "out"
    result = subprocess.run([WVN, "study", str(tmp_path / "study.yaml"), "--out", str(out), "--backend", "ray",
                             "--address", cluster, "--ship-recordings"], capture_output=True, text=True, timeout=300,
                            env=ENV)
    assert result.returncode == 0, result.stdout + result.stderr
    copies = set()
    try:
        logs = [*(out / "cells" / "slic" / "walk").glob("seed*/log.txt"), *(out / "prepass").glob("*/*/*/log.txt")]
        assert len(logs) == 4  # two cells, two pre-pass jobs (the 2-CPU cluster runs two cells at once)
        for log in logs:
            copies.update(re.findall(r"recording shipped with the task, at (\S+)", log.read_text()))
        assert len(copies) == 1 and (copy := Path(copies.pop())).name != "walk" and copy.parent.name == "wvn-recordings"
        copies.add(str(copy))
        cell = out / "cells" / "slic" / "walk" / "seed0"
        assert json.loads((cell / "cell.json").read_text())["recording"] == str((tmp_path / "walk").resolve())
        assert json.loads((cell / "metrics.json").read_text())["source"] == str(copy)
        ref = tmp_path / "ref"
        run_replay(load_config("offline", ["runtime.overlays=0", "learning.seed=0"]), tmp_path / "walk", ref,
                   progress=False)
        a, b = (torch.load(folder / "model.pt", weights_only=True)["model"]["state_dict"] for folder in (cell, ref))
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    finally:
        for copy in copies:
            shutil.rmtree(copy, ignore_errors=True)
    wrong = subprocess.run([WVN, "study", str(tmp_path / "study.yaml"), "--ship-recordings"], capture_output=True,
                           text=True, timeout=60)
    assert wrong.returncode == 2 and "--backend ray" in wrong.stderr


def test_a_local_instance_warms_up_a_worker_per_slot_before_any_cell_and_a_cluster_does_not(cluster, monkeypatch):
    # as the process pool's workers import while the study loads, so do a local instance's Ray workers:
    # each slot's worker process has what a cell needs imported before the first cell (or pre-pass job)
    from wvn_plugins.runtime.study.ray_backend import RayBackend

    monkeypatch.setenv("RAY_AUTH_MODE", "disabled")
    on_cluster = RayBackend(cluster)
    on_cluster.connect()
    assert on_cluster._warming == []  # a cluster's nodes, many and shared, import at their first task
    on_cluster._ray.shutdown()
    local = RayBackend()
    ray = local.connect()
    try:
        slots = int(ray.cluster_resources()["CPU"])
        assert len(local._warming) == local.workers == slots
        ray.get(local._warming, timeout=120)
        probe = ray.remote(num_cpus=1)(lambda: "wvn_plugins.runtime.replay" in sys.modules)
        assert ray.get([probe.remote() for _ in range(slots)], timeout=60) == [True] * slots
    finally:
        ray.shutdown()
