"""The `wvn` command of this environment, run as a user runs it."""

import subprocess
import sys
from pathlib import Path

WVN = str(Path(sys.executable).with_name("wvn"))


def wvn(*args) -> subprocess.CompletedProcess:
    """`wvn ARGS...` in a subprocess; output captured as text."""
    return subprocess.run([WVN, *map(str, args)], capture_output=True, text=True, timeout=600)
