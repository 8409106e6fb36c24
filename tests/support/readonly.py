"""A folder made read-only for a test, also for root."""

import contextlib
import os
import shutil
import subprocess
from pathlib import Path

import pytest


@contextlib.contextmanager
def read_only(folder: Path):
    """A folder nothing can be written into, also by root (who ignores permission bits): immutable."""
    dirs = [folder, *[p for p in folder.rglob("*") if p.is_dir()]]
    if os.geteuid() == 0:
        if shutil.which("chattr") is None:
            pytest.skip("root without chattr: no way to make a folder read-only here")
        subprocess.run(["chattr", "+i", *map(str, dirs)], check=True)
    else:
        for d in dirs:
            d.chmod(0o555)
    try:
        yield
    finally:
        if os.geteuid() == 0:
            subprocess.run(["chattr", "-i", *map(str, dirs)], check=True)
        else:
            for d in dirs:
                d.chmod(0o755)
