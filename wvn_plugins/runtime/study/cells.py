"""A cell of a study, one (config, recording, seed), and what its folder holds.

OUT/cells/CONFIG/RECORDING/seedN/ holds the cell's identity (cell.json), its log
(log.txt) and what its replay writes; it is done when it holds a finished metrics.json
(and, with held-out views, their heldout.json). Every backend runs a cell the same way
(`worker.run_cell`) and reports it as a `Status`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Protocol, Sequence

from ...core.errors import CheckpointError, ConfigError
from ...core.files import CHECKPOINT, METRICS
from ...report.metrics import RunMetrics, read_metrics

CELL, LOG, HELDOUT, HELDOUT_RESULT = "cell.json", "log.txt", "heldout", "heldout.json"

Status = int | str  # the exit status of the cell's run (0: done), or why it has none (its process died, ...)


@dataclass
class Cell:
    config: str
    recording: str
    seed: int
    identity: dict  # what the run in the folder must have been started with: config, recording, seed
    heldout: str | None
    feature_cache: dict | None = None  # {"folder": absolute path, "limit": bytes}: not part of the identity

    @property
    def name(self) -> str:
        return f"{self.config}/{self.recording}/seed{self.seed}"

    def folder(self, out: Path) -> Path:
        return out / "cells" / self.config / self.recording / f"seed{self.seed}"


class Backend(Protocol):
    """Runs cells, each through `worker.run_cell` in a process of its own, and calls `done(cell, status,
    seconds)` in the calling thread as each one ends, and `tick()` (if given) there about every half second
    while it waits. The jobs of `before` (the feature pre-pass) run first, the same way: no cell starts before
    they all ended. Ctrl-C or SIGTERM stops the running cells (once, with SIGTERM: the replay checkpoints)
    and raises KeyboardInterrupt."""

    def run(self, cells: list[Cell], states: dict[str, str], out: Path,
            done: Callable[[Cell, Status, float], None], tick: Callable[[], None] | None = None,
            before: Sequence[Cell] = ()) -> None: ...


def cell_state(cell: Cell, out: Path) -> str:
    """'done', 'heldout' (run done, held-out views to predict), 'resume' (a checkpoint to continue from) or
    'new'; refuses a folder that holds another cell's run."""
    folder = cell.folder(out)
    if (folder / CELL).is_file():
        saved = json.loads((folder / CELL).read_text())
        changed = [k for k in cell.identity if saved.get(k) != cell.identity[k]]
        if changed:
            raise ConfigError(f"{folder} holds a run with another {' and '.join(changed)} than cell {cell.name} "
                              "of the study now asks for; remove that folder or choose another --out")
    if finished_metrics(folder) is not None:
        return "done" if cell.heldout is None or heldout_result(folder, cell.heldout) else "heldout"
    return "resume" if (folder / CHECKPOINT).is_file() else "new"


def prepare(cell: Cell, out: Path, state: str) -> Path:
    """The cell's folder, holding its identity and a log that says when it started and how ('new', ...)."""
    folder = cell.folder(out)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / CELL).write_text(json.dumps({**cell.identity, "heldout": cell.heldout,
                                           "feature_cache": cell.feature_cache}, indent=1))
    with open(folder / LOG, "a") as log:
        log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {state}\n")
    return folder


def heldout_result(folder: Path, heldout: str) -> dict | None:
    """The cell's scores on the held-out views, if they were made from `heldout`."""
    try:
        result = json.loads((folder / HELDOUT_RESULT).read_text())
    except (OSError, ValueError):
        return None
    return result if result.get("heldout") == heldout else None


def finished_metrics(folder: Path) -> RunMetrics | None:
    """The cell's metrics.json, read through its schema, if its run finished."""
    try:
        metrics = read_metrics(folder / METRICS)
    except CheckpointError:
        return None
    return metrics if metrics.finished else None


def last_line(log: Path) -> str:
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    return lines[-1] if lines else "no output"
