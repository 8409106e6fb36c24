"""`run_study`: check the STUDY.yaml, run the cells not done yet on a backend, write the results.

A cell is done when its folder holds a finished metrics.json (and, with held-out views,
its heldout.json); a half-done cell continues from its checkpoint. At the end the
tables (study.csv, study.md, cells.csv) and the loss curves (loss_curves.png) are
written from what the cell folders hold, so they always describe every finished cell.
"""

from __future__ import annotations

import os
from pathlib import Path

from ...core.errors import ConfigError
from ...report.study import CellResult, ReportSpec, cell_values, column_names, write_tables
from .cells import LOG, Backend, Cell, Status, cell_state, finished_metrics, heldout_result, last_line
from .pool import ProcessPool
from .spec import Study, load_study, simulate_missing


def run_study(path: str | Path, out: str | Path | None = None, workers: int = 1, threads: int | None = None,
              echo=print, backend: Backend | None = None) -> dict:
    """Run what is not done yet, then write the tables and the picture; returns counts and file paths.

    The cells run on `backend`, by default a `ProcessPool` of `workers` x `threads`."""
    if workers < 1 or (threads is not None and threads < 1):
        raise ConfigError(f"--workers {workers}, --threads {threads}: expected integers >= 1")
    study = load_study(path, out)
    out = study.out
    threads = threads or max(1, (os.cpu_count() or 1) // workers)
    states = {cell.name: cell_state(cell, out) for cell in study.cells}
    simulate_missing(study, echo)
    todo = [cell for cell in study.cells if states[cell.name] != "done"]
    spec = study.spec
    echo(f"study {study.path}: {len(study.cells)} cells ({len(spec.configs)} configs x {len(spec.seeds)} seeds x "
         f"{len(spec.recordings)} recordings); skipped: {len(study.cells) - len(todo)} done; running {len(todo)} "
         f"with {workers} workers x {threads} torch threads -> {out}")
    failed = _run(backend or ProcessPool(workers, threads), todo, states, out, echo, study)
    files = write_results(study, out)
    echo(files["table"])
    echo("wrote: " + ", ".join(str(files[k]) for k in ("csv", "md", "cells", "curves")))
    for name, line in failed.items():
        echo(f"FAILED {name}: {line}")
    return {"cells": len(study.cells), "skipped": len(study.cells) - len(todo), "ran": len(todo),
            "failed": failed, "out": out, **files}


def _run(backend: Backend, todo: list[Cell], states: dict[str, str], out: Path, echo, study: Study) -> dict[str, str]:
    """The cells on the backend, a line as each ends; returns why each failed cell failed."""
    failed: dict[str, str] = {}
    ended = 0

    def done(cell: Cell, rc: Status, seconds: float) -> None:
        nonlocal ended
        ended += 1
        folder = cell.folder(out)
        how = {"new": "done", "resume": "resumed, done", "heldout": "held-out views predicted"}[states[cell.name]]
        if rc == 0:
            brief = _brief(folder, study.spec.report, study.starts[cell.recording])
            echo(f"[{ended}/{len(todo)}] {cell.name}: {how} in {seconds:.1f} s{brief}")
        else:
            why = rc if isinstance(rc, str) else f"exit status {rc}"
            failed[cell.name] = f"{why}: {last_line(folder / LOG)} (log: {folder / LOG})"
            echo(f"[{ended}/{len(todo)}] {cell.name}: FAILED after {seconds:.1f} s, {failed[cell.name]}")

    backend.run(todo, states, out, done)
    return failed


def _brief(folder: Path, report: ReportSpec, start: float) -> str:
    """The cell's steps and its numbers under the names and definitions of the table's columns."""
    metrics = finished_metrics(folder)
    if metrics is None:
        return ""
    values = cell_values(metrics, start, report)
    names = column_names(report)
    shown = [f"{names[k]} {values[k]:.3f}" for k in ("auroc", "accuracy") if values[k] is not None]
    return f" ({metrics.training.steps} steps" + "".join(f", {s}" for s in shown) + ")"


def write_results(study: Study, out: Path) -> dict:
    """study.csv and study.md (a row per config), cells.csv (a row per cell), loss_curves.png."""
    results = []
    for cell in study.cells:
        folder = cell.folder(out)
        metrics = finished_metrics(folder)
        heldout = heldout_result(folder, cell.heldout) if cell.heldout else None
        ok = metrics is not None and (cell.heldout is None or heldout is not None)
        results.append(CellResult(cell.config, cell.recording, cell.seed, folder.relative_to(out),
                                  metrics if ok else None, heldout, study.starts[cell.recording]))
    return write_tables(out, study.path.name, list(study.spec.configs), results, study.spec.report)
