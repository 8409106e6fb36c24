"""Wall time of the commands that only read presets, list plugins or check a config (no torch imported).

    .venv/bin/python benchmarks/cli.py [--runs 5]
    from benchmarks.cli import main; rows = main(runs=5)

Each command is the installed `wvn` script in a fresh process, its output discarded; the row
gives the median, min and max wall seconds over `runs` runs and the load average at the end
(the machine is shared: a loaded one slows every command alike). `wvn --version` is the floor:
the interpreter and the command line's own start.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

WVN = str(Path(sys.executable).with_name("wvn"))
COMMANDS = ("--version", "presets", "plugins", "config show offline", "config show paper-stego")


def main(runs: int = 5, commands: tuple[str, ...] = COMMANDS) -> list[dict]:
    rows = []
    for command in commands:
        walls = []
        for _ in range(runs):
            started = time.perf_counter()
            subprocess.run([WVN, *command.split()], check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - started)
        rows.append({"command": f"wvn {command}", "runs": runs, "median_s": statistics.median(walls),
                     "min_s": min(walls), "max_s": max(walls), "load_avg": os.getloadavg()[0]})
        print(f"wvn {command}: median {rows[-1]['median_s']:.2f} s ({min(walls):.2f}-{max(walls):.2f})",
              file=sys.stderr)
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="fresh processes per command (default 5)")
    main(parser.parse_args().runs)
