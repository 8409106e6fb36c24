"""Checkpoints: atomic under SIGKILL, never executing code from a file, clear errors."""

import os
import pickle
import random
import signal
import subprocess
import sys
import textwrap
import time

import pytest
import torch

from wvn_plugins.core import checkpoint
from wvn_plugins.core.errors import CheckpointError

WRITER = textwrap.dedent("""
    import sys, torch
    from wvn_plugins.core.checkpoint import save_atomic
    path = sys.argv[1]
    n = 0
    while True:
        n += 1
        # the payload is self-checking: every element equals the counter
        save_atomic({"n": n, "data": torch.full((1_000_000,), float(n))}, path, kind="test-checkpoint")
        print(n, flush=True)
""")


def test_sigkill_at_random_moments_never_leaves_a_checkpoint_that_loads_wrong(tmp_path):
    path = tmp_path / "mission.ckpt"
    rng = random.Random(1)
    last_seen = 0
    for _ in range(12):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True)
        proc.stdout.readline()  # at least one checkpoint is complete
        time.sleep(rng.uniform(0.0, 0.25))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        state = checkpoint.load(path, "test-checkpoint")
        n = state["n"]
        assert torch.all(state["data"] == float(n)), "a checkpoint mixed two writes"
        assert n >= 1
        last_seen = n
    assert last_seen >= 1
    # temporary files of killed writers are cleaned up by the next successful write
    checkpoint.save_atomic({"n": 0}, path, kind="test-checkpoint")
    assert [p.name for p in tmp_path.iterdir()] == ["mission.ckpt"]


class Exploit:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


MARKER = None


def test_a_file_with_code_is_refused_and_not_run(tmp_path):
    global MARKER
    MARKER = tmp_path / "pwned"
    path = tmp_path / "model.pt"
    with open(path, "wb") as f:
        torch.save({"kind": "wvn-model", "version": 1, "payload": Exploit()}, f)
    with pytest.raises(CheckpointError, match="not loaded"):
        checkpoint.load(path, "wvn-model")
    assert not MARKER.exists()


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_wrong_kind_version_missing_and_corrupt(tmp_path):
    path = tmp_path / "x.pt"
    checkpoint.save_atomic({"a": 1}, path, kind="mission-checkpoint")
    with pytest.raises(CheckpointError, match="is not a wvn-model .found kind 'mission-checkpoint'"):
        checkpoint.load(path, "wvn-model")
    torch.save({"kind": "wvn-model", "version": 99}, path)
    with pytest.raises(CheckpointError, match="format version 99"):
        checkpoint.load(path, "wvn-model")
    with pytest.raises(CheckpointError, match="does not exist"):
        checkpoint.load(tmp_path / "nope.pt", "wvn-model")
    checkpoint.save_atomic({"a": torch.arange(10000)}, path, kind="wvn-model")
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="corrupt"):
        checkpoint.load(path, "wvn-model")
    path.write_bytes(pickle.dumps([1, 2, 3]))
    with pytest.raises(CheckpointError):
        checkpoint.load(path, "wvn-model")


def test_unwritable_folder_is_refused_before_a_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(CheckpointError, match="is not writable"):
        checkpoint.check_writable(blocker / "out")
    with pytest.raises(CheckpointError, match="MiB free"):
        checkpoint.check_writable(tmp_path, need_bytes=2**62)
