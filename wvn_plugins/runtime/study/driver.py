"""`run_study`: check the STUDY.yaml, run the cells not done yet on a backend, write the results.

A cell is done when its folder holds a finished metrics.json (and, with held-out views,
its heldout.json); a half-done cell continues from its checkpoint. At the end the
tables (study.csv, study.md, cells.csv) and the loss curves (loss_curves.png) are
written from what the cell folders hold, so they always describe every finished cell.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from ...report.study import CellResult, ReportSpec, cell_values, column_names, write_tables
from .cells import LOG, Backend, Cell, Status, cell_state, finished_metrics, heldout_result, last_line
from ...core.cache import DEFAULT_LIMIT
from .pool import ProcessPool, check_workers
from .prepass import PrepassJob, prepass_jobs
from .spec import Study, load_study, simulate_missing

CACHE = "feature-cache"  # OUT/feature-cache: the study's own feature cache by default


def run_study(path: str | Path, out: str | Path | None = None, workers: int = 1, threads: int | None = None,
              echo=print, backend: Backend | None = None, status_period: float | None = 30.0,
              feature_cache: str | Path | bool | None = None, feature_cache_limit: int = DEFAULT_LIMIT) -> dict:
    """Run what is not done yet, then write the tables and the picture; returns counts and file paths.

    The cells share one feature cache: `feature_cache` names its folder (None: OUT/feature-cache; False:
    none), `feature_cache_limit` its size in bytes.

    The cells run on `backend`, by default a `ProcessPool` of `workers` x `threads` (None: the cores shared
    out), started before the study is loaded. Each cell's line as it
    ends gives the time left at the rate so far; every `status_period` wall-clock seconds (None: never) a
    line says where each running cell is (the last line of its log: the replay's progress)."""
    pool = None
    if backend is None:  # started now: its workers import torch and the runtime while the study loads
        backend = pool = ProcessPool(workers, threads).start()  # checks --workers and --threads itself
    else:
        check_workers(workers, threads)
    try:
        return _plan_and_run(path, out, workers, echo, backend, status_period, feature_cache, feature_cache_limit)
    finally:
        if pool is not None:
            pool.close()


def _plan_and_run(path, out, workers: int, echo, backend: Backend, status_period, feature_cache,
                  feature_cache_limit: int) -> dict:
    """`run_study` once its backend is chosen (and its workers started)."""
    study = load_study(path, out)
    out = study.out
    states = {cell.name: cell_state(cell, out) for cell in study.cells}
    simulate_missing(study, echo)
    todo = [cell for cell in study.cells if states[cell.name] != "done"]
    cache = None if feature_cache is False else \
        Path(feature_cache if isinstance(feature_cache, (str, Path)) else out / CACHE).resolve()
    for cell in todo:
        cell.feature_cache = {"folder": str(cache), "limit": feature_cache_limit} if cache else None
    spec = study.spec
    echo(f"study {study.path}: {len(study.cells)} cells ({len(spec.configs)} configs x {len(spec.seeds)} seeds x "
         f"{len(spec.recordings)} recordings); skipped: {len(study.cells) - len(todo)} done; running {len(todo)} "
         f"with {getattr(backend, 'description', type(backend).__name__)} -> {out}"
         + (f"; feature cache {cache}" if cache else ""))
    replays = [cell for cell in todo if states[cell.name] != "heldout"]
    jobs = prepass_jobs(replays, getattr(backend, "workers", workers)) if cache else []  # a job per worker
    failed = _run(backend, jobs, todo, states, out, echo, study, status_period)
    files = write_results(study, out)
    echo(files["table"])
    echo("wrote: " + ", ".join(str(files[k]) for k in ("csv", "md", "cells", "curves")))
    for name, line in failed.items():
        echo(f"FAILED {name}: {line}")
    return {"cells": len(study.cells), "skipped": len(study.cells) - len(todo), "ran": len(todo),
            "failed": failed, "out": out, **files}


def _run(backend: Backend, jobs: list[PrepassJob], todo: list[Cell], states: dict[str, str], out: Path, echo,
         study: Study, status_period: float | None = None) -> dict[str, str]:
    """The pre-pass's jobs, then the cells, on the backend: a line as each ends (and where the running ones are,
    every `status_period` seconds); returns why each failed cell failed. A failed job leaves its frames to
    the cells."""
    failed: dict[str, str] = {}
    ended_names: set[str] = set()
    begin = time.monotonic()
    started = {"jobs": begin, "cells": begin}  # when the first cell started: the cells' time left counts from it
    next_status = [begin + status_period if status_period else math.inf]
    if jobs:
        groups = len({(job.config, job.recording) for job in jobs})
        echo(f"feature pre-pass: {groups} group{'s' * (groups > 1)} of cells with the same features, "
             f"{len(jobs)} jobs, each a share of the frames")

    def tick() -> None:
        now = time.monotonic()
        if now < next_status[0]:
            return
        next_status[0] = now + (status_period or math.inf)
        pre = len([name for name in ended_names if name.startswith("pre-pass ")]) < len(jobs)
        items, noun = (jobs, "pre-pass jobs") if pre else (todo, "cells")
        running = [c for c in items if c.name not in ended_names and _started_since(c.folder(out), begin)]
        if running:
            ended = len([c for c in items if c.name in ended_names])
            echo(f"{now - begin:.0f} s, {ended}/{len(items)} {noun} ended; running: " +
                 "; ".join(f"{c.name}: {last_line(c.folder(out) / LOG)}" for c in running))

    def done(cell: Cell, rc: Status, seconds: float) -> None:
        ended_names.add(cell.name)
        folder = cell.folder(out)
        why = rc if isinstance(rc, str) else f"exit status {rc}"
        if isinstance(cell, PrepassJob):
            ended = len([job for job in jobs if job.name in ended_names])
            if rc == 0:
                echo(f"[pre-pass {ended}/{len(jobs)}] {last_line(folder / LOG)}")
            else:
                echo(f"[pre-pass {ended}/{len(jobs)}] {cell.name}: FAILED after {seconds:.1f} s, {why}: "
                     f"{last_line(folder / LOG)} (log: {folder / LOG}); its cells compute the features they miss")
            if ended == len(jobs):
                echo(f"feature pre-pass done in {time.monotonic() - begin:.1f} s")
                started["cells"] = time.monotonic()
            return
        ended = len([c for c in todo if c.name in ended_names])
        eta = _eta(started["cells"], ended, len(todo))
        if rc == 0:
            how = {"new": "done", "resume": "resumed, done", "heldout": "held-out views predicted"}[states[cell.name]]
            brief = _brief(folder, study.spec.report, study.starts[cell.recording])
            echo(f"[{ended}/{len(todo)}] {cell.name}: {how} in {seconds:.1f} s{brief}{eta}")
        else:
            failed[cell.name] = f"{why}: {last_line(folder / LOG)} (log: {folder / LOG})"
            echo(f"[{ended}/{len(todo)}] {cell.name}: FAILED after {seconds:.1f} s, {failed[cell.name]}{eta}")

    backend.run(todo, {**states, **{job.name: "new" for job in jobs}}, out, done, tick, before=jobs)
    return failed


def _eta(begin: float, ended: int, total: int) -> str:
    """"; 3 left, about 2 min 10 s more" at the rate cells have ended so far (all workers together)."""
    left = total - ended
    if left <= 0:
        return ""
    seconds = (time.monotonic() - begin) / ended * left
    return f"; {left} left, about {_duration(seconds)} more"


def _duration(seconds: float) -> str:
    minutes, rest = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes} min" if hours else f"{minutes} min {rest} s" if minutes else f"{rest} s"


def _started_since(folder: Path, begin: float) -> bool:
    """The cell's log was written since `begin` (wall-clock, as time.monotonic counts): it is running."""
    try:
        age = time.time() - (folder / LOG).stat().st_mtime
    except OSError:
        return False
    return age <= time.monotonic() - begin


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
