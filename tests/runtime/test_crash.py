"""Crash safety of `wvn run`: SIGKILL at random moments, a full disk, a read-only disk.

- `wvn run` is killed with SIGKILL four times (once exactly while a checkpoint is being
  written); each `wvn run --resume OUT` continues from the last complete checkpoint, and
  the console script's final resume ends with the mission of an uninterrupted run, down
  to the model's bits. A checkpoint cut short is refused, never loaded.
- Disk faults on a real filesystem: a 64 MiB tmpfs mounted in a private mount namespace
  (``unshare -m``, so nothing leaks into the host) holds the output folder. Too little
  room or a read-only disk refuses the run before it starts; filling the disk (ENOSPC) or remounting it
  read-only (EROFS) mid-run stops the run with a one-paragraph error, keeps the last
  good checkpoint, leaves no temporary file, and the run resumes once there is room.
  Needs root (or user namespaces) for the mount; skipped otherwise.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import random
import shutil
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import torch

from tests.support import scenes
from wvn_plugins.core import checkpoint
from wvn_plugins.config import load_config
from wvn_plugins.core.errors import CheckpointError
from wvn_plugins.core.files import CHECKPOINT, MODEL
from wvn_plugins.runtime.replay import Replay, resume_replay, run_replay
from tests.support.cli import WVN

SETTINGS = ["runtime.overlays=0", "runtime.checkpoint_period=0.2"]


@pytest.fixture(scope="module")
def walk(tmp_path_factory):
    path = tmp_path_factory.mktemp("walk") / "recording"
    scenes.write_walk(path, length=12.0)  # long enough that four kills land before the end
    return path


@pytest.fixture(scope="module")
def reference(walk, tmp_path_factory):
    """The uninterrupted run (the checkpoint period does not change what is learned)."""
    out = tmp_path_factory.mktemp("reference")
    metrics = run_replay(load_config("offline", [*SETTINGS, "runtime.checkpoint_period=1000"]), walk, out,
                         progress=False)
    return metrics, torch.load(out / MODEL, weights_only=True)["model"]["state_dict"]


def same_model(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def wait_for(condition, proc, timeout=120.0, poll=0.005) -> bool:
    """Poll until `condition()` or the process ends; True when the condition was met."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        if proc.poll() is not None:
            return False
        time.sleep(poll)
    raise AssertionError("timed out")


class Forked:
    """`wvn ARGS` in a process forked from a server that has imported torch and every plugin.

    The same `wvn_plugins.cli.main` the console script runs, in its own process, killed by
    a real signal; only the ~5 s of imports per start are saved (multiprocessing's
    forkserver, which runs nothing of torch before it forks).
    """

    _context = None

    def __init__(self, *args: str):
        if Forked._context is None:
            from importlib.metadata import entry_points

            Forked._context = multiprocessing.get_context("forkserver")
            Forked._context.set_forkserver_preload(
                ["wvn_plugins.cli", "wvn_plugins.runtime.replay"] + [ep.value for ep in entry_points(group="wvn_plugins")])
        code = f"import sys; from wvn_plugins.cli import main; sys.exit(main({list(args)!r}))"
        self.process = Forked._context.Process(target=exec, args=(code,))
        self.process.start()
        self.pid = self.process.pid

    def poll(self):
        return self.process.exitcode

    def kill(self) -> int:
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:  # it ended, and the forkserver (its parent) reaped it, before the signal
            pass
        self.process.join()
        return self.process.exitcode


def test_sigkill_at_random_moments_then_resume_ends_like_an_uninterrupted_run(walk, reference, tmp_path):
    out = tmp_path / "out"
    rng = random.Random(20240607)
    ckpt = out / CHECKPOINT
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    first = ["run", "offline", "--recording", str(walk), "--out", str(out), "--quiet",
             *[x for s in SETTINGS for x in ("--set", s)]]
    progress, killed_mid_write = [], 0
    for attempt in range(4):
        before = ckpt.stat().st_mtime_ns if ckpt.exists() else 0
        proc = Forked(*(first if attempt == 0 else ["run", "--resume", str(out), "--quiet"]))
        # this process has written a checkpoint of its own: killing it now must lose nothing before that
        if not wait_for(lambda: ckpt.exists() and ckpt.stat().st_mtime_ns > before, proc):
            pytest.fail(f"run ended (exit code {proc.poll()}) before its first checkpoint")
        partial = out / f".{CHECKPOINT}.{proc.pid}.tmp"
        if attempt == 1:  # kill it while it writes the next checkpoint: the temporary file exists
            wait_for(partial.exists, proc, poll=0.0005)
        else:
            time.sleep(rng.uniform(0.0, 0.5))
        code = proc.kill()
        killed_mid_write += partial.exists()  # left behind: the write was cut off before its rename
        if code == 0:
            break  # it finished before the signal landed
        assert code == -signal.SIGKILL
        saved = checkpoint.load(ckpt, "wvn-mission")  # complete, whatever the moment
        assert not saved["replay"]["finished"]
        progress.append(saved["replay"]["events_done"])
    assert len(progress) >= 3 and progress == sorted(set(progress)), progress  # each run moved on
    assert killed_mid_write >= 1
    # the console script itself finishes the run
    done = subprocess.run([WVN, "run", "--resume", str(out), "--quiet"], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    expected, model = reference
    assert metrics["finished"] and metrics["mission"]["nodes"] == expected["mission"]["nodes"]
    assert metrics["mission"]["valid_nodes"] == expected["mission"]["valid_nodes"]
    assert metrics["training"]["steps"] == expected["training"]["steps"]
    assert metrics["frames"] == expected["frames"]
    assert same_model(torch.load(out / MODEL, weights_only=True)["model"]["state_dict"], model)
    assert not list(out.glob(".*.tmp"))  # killed writers' temporary files are cleaned up


def test_a_checkpoint_cut_short_is_refused_not_loaded(walk, tmp_path):
    out = tmp_path / "out"
    run_replay(load_config("offline", SETTINGS), walk, out, progress=False, stop_at=2.0)
    data = (out / CHECKPOINT).read_bytes()
    for cut in (len(data) // 2, len(data) - 10, 100):
        (out / CHECKPOINT).write_bytes(data[:cut])
        with pytest.raises(CheckpointError, match="corrupt"):
            Replay.resume(out, progress=False)
    # a complete file of another kind, or with a part missing, is refused too
    saved = torch.load(out / MODEL, weights_only=True)
    torch.save(saved, out / CHECKPOINT)
    with pytest.raises(CheckpointError, match="is not a wvn-mission"):
        Replay.resume(out, progress=False)
    (out / CHECKPOINT).write_bytes(data)
    saved = torch.load(out / CHECKPOINT, weights_only=True)
    for broken in ("learner", "replay", "frames"):
        partial = {k: v for k, v in saved.items() if k != broken}
        torch.save(partial, out / CHECKPOINT)
        with pytest.raises(CheckpointError, match=f"does not hold a complete mission.*'{broken}'"):
            Replay.resume(out, progress=False)


def test_resume_keeps_the_frames_the_scheduler_holds(walk, tmp_path):
    """With runtime.max_frame_rate the scheduler holds a frame between ticks: a checkpoint must keep it."""
    settings = [*SETTINGS, "runtime.max_frame_rate=3", "runtime.checkpoint_period=1000"]
    whole = run_replay(load_config("offline", settings), walk, tmp_path / "whole", progress=False)
    for stop in (1.31, 4.05):
        out = tmp_path / f"stopped_{stop}"
        run_replay(load_config("offline", settings), walk, out, progress=False, stop_at=stop)
        resumed = resume_replay(out, progress=False)
        assert resumed["frames"] == whole["frames"], stop
        assert resumed["mission"]["nodes"] == whole["mission"]["nodes"], stop
        a = torch.load(tmp_path / "whole" / MODEL, weights_only=True)["model"]["state_dict"]
        b = torch.load(out / MODEL, weights_only=True)["model"]["state_dict"]
        assert same_model(a, b), stop


# --- disk faults on a real, small filesystem ----------------------------------------------------

DRIVER = textwrap.dedent('''
    """Runs inside `unshare -m`: mounts a 64 MiB tmpfs, runs wvn on it, fills it, reports JSON."""
    import contextlib, errno, io, json, os, shutil, subprocess, sys, threading, time
    from pathlib import Path

    disk, walk = Path(sys.argv[1]), sys.argv[2]
    report = {}
    try:
        subprocess.run(["mount", "--make-rprivate", "/"], check=True, capture_output=True)
        subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(disk)], check=True,
                       capture_output=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        print(json.dumps({"skip": f"cannot mount a tmpfs: {exc}"}))
        sys.exit(0)

    from wvn_plugins.core import checkpoint
    from wvn_plugins.cli import main as wvn

    SETTINGS = ["--set", "runtime.overlays=0", "--set", "runtime.checkpoint_period=0.2"]

    def cli(*args):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            code = wvn(list(args))
        return code, err.getvalue()

    def fill(leave):
        fd = os.open(disk / "filler", os.O_CREAT | os.O_WRONLY)
        try:
            for _ in range(100):  # the run writes beside it: what was free a moment ago may not be now
                free = shutil.disk_usage(disk).free
                try:
                    os.posix_fallocate(fd, 0, os.fstat(fd).st_size + max(free - leave, 1))
                    return
                except OSError as exc:
                    if exc.errno != errno.ENOSPC:
                        raise
            raise RuntimeError(f"{disk} could not be filled to {leave} bytes free")
        finally:
            os.close(fd)

    def files(folder):
        return sorted(p.name for p in Path(folder).iterdir()) if Path(folder).is_dir() else []

    # 1. too little room: refused before the run starts
    fill(leave=10 * 2**20)
    code, err = cli("run", "offline", "--recording", walk, "--out", str(disk / "small"), "--quiet", *SETTINGS)
    report["small"] = {"code": code, "stderr": err, "files": files(disk / "small")}
    (disk / "filler").unlink()
    subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
    code, err = cli("run", "offline", "--recording", walk, "--out", str(disk / "small" / "ro"), "--quiet", *SETTINGS)
    report["read_only"] = {"code": code, "stderr": err}
    subprocess.run(["mount", "-o", "remount,rw", str(disk)], check=True)

    # 2. the disk fills up (ENOSPC), 3. the disk turns read-only (EROFS), each once the first checkpoint exists
    for name, fault, undo in (
        ("enospc", lambda: fill(leave=64 * 1024), lambda: (disk / "filler").unlink()),
        ("erofs", lambda: subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True),
         lambda: subprocess.run(["mount", "-o", "remount,rw", str(disk)], check=True)),
    ):
        out = disk / name
        ckpt = out / "checkpoint.pt"

        def strike():
            while not ckpt.exists():
                time.sleep(0.002)
            fault()
        striker = threading.Thread(target=strike, daemon=True)
        striker.start()
        code, err = cli("run", "offline", "--recording", walk, "--out", str(out), "--quiet", *SETTINGS)
        striker.join(5)
        entry = {"code": code, "stderr": err, "files": files(out)}
        try:
            saved = checkpoint.load(ckpt, "wvn-mission")
            entry["checkpoint"] = {"events_done": saved["replay"]["events_done"], "finished": saved["replay"]["finished"]}
        except Exception as exc:
            entry["checkpoint"] = f"{type(exc).__name__}: {exc}"
        undo()
        code, err = cli("run", "--resume", str(out), "--quiet")
        metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else None
        entry["resume"] = {"code": code, "stderr": err, "files": files(out),
                           "nodes": metrics and metrics["mission"]["nodes"], "finished": metrics and metrics["finished"]}
        report[name] = entry
    print(json.dumps(report))
''')


@pytest.fixture(scope="module")
def disk_faults(walk, tmp_path_factory):
    if shutil.which("unshare") is None:
        pytest.skip("unshare(1) is not installed")
    folder = tmp_path_factory.mktemp("disk")
    (folder / "mnt").mkdir()
    (folder / "driver.py").write_text(DRIVER)
    result = subprocess.run(["unshare", "-m", sys.executable, str(folder / "driver.py"), str(folder / "mnt"),
                             str(walk)], capture_output=True, text=True, timeout=300)
    if result.returncode != 0 and "unshare failed" in result.stderr:
        pytest.skip(f"no private mount namespace here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    if "skip" in report:
        pytest.skip(report["skip"])
    return report


def test_too_little_room_or_a_read_only_disk_is_refused_before_the_run_starts(disk_faults):
    small = disk_faults["small"]
    assert small["code"] == 2
    assert small["stderr"].startswith("wvn: error: ") and "MiB free" in small["stderr"]
    assert "Traceback" not in small["stderr"]
    assert small["files"] == []  # nothing was started
    read_only = disk_faults["read_only"]
    assert read_only["code"] == 2 and "is not writable (Read-only file system)" in read_only["stderr"]
    assert "Traceback" not in read_only["stderr"]


@pytest.mark.parametrize("fault, reason", [("enospc", "No space left on device"), ("erofs", "Read-only file system")])
def test_a_disk_fault_mid_run_stops_cleanly_and_keeps_the_last_checkpoint(disk_faults, reference, fault, reason):
    entry = disk_faults[fault]
    assert entry["code"] == 2, entry["stderr"]
    stderr = entry["stderr"]
    assert stderr.startswith("wvn: error: cannot write") and reason in stderr and "Traceback" not in stderr
    assert "the previous file is kept" in stderr and "wvn run --resume" in stderr
    assert stderr.count("\n") == 1  # one paragraph
    assert isinstance(entry["checkpoint"], dict), entry["checkpoint"]  # the last good one loads
    assert not entry["checkpoint"]["finished"] and entry["checkpoint"]["events_done"] > 0
    assert entry["files"] == ["checkpoint.pt"]  # no partial temporary file is left behind
    resume = entry["resume"]
    assert resume["code"] == 0, resume["stderr"]
    assert resume["finished"] and resume["nodes"] == reference[0]["mission"]["nodes"]
