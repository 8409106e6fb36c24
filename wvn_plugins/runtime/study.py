"""`wvn study STUDY.yaml`: a grid of configs x seeds x recordings, one replay per cell (docs/studies.md).

Everything in the STUDY.yaml is checked before any cell runs: the keys, every cell's
config (through `load_config`, with the study's overrides and the cell's seed), the
recordings and the held-out folders. The cells then run in ``workers`` worker processes
(``python -m wvn_plugins.runtime.study THREADS``, torch and the plugins imported once per worker),
one cell at a time each: a cell that raises fails alone, a worker that dies (a segfault,
the OOM killer) fails only the cell it ran and is replaced. Each cell's log is kept in its
folder. A cell is done when its folder holds a finished metrics.json (and, with
held-out views, its heldout.json); a half-done cell continues from its checkpoint
(`resume_replay`, bit for bit the uninterrupted run). At the end the tables
(study.csv, study.md, cells.csv) and the loss curves (loss_curves.png) are written from
what the cell folders hold, so they always describe every finished cell.
"""

from __future__ import annotations

import csv
import json
import math
import os
import queue
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time
from bisect import bisect_right
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import ErrorDetails

from ..config import load_config
from ..core.errors import CheckpointError, ConfigError, InputError, RecordingError
from ..core.files import CHECKPOINT, METRICS, MODEL
from ..report.metrics import RunMetrics, read_metrics
from .run import StopSignals
from ..data.recording import Recording

CELL, LOG, HELDOUT = "cell.json", "log.txt", "heldout"
NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]*$")  # config and recording names are folder names


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class ReportSpec(_Strict):
    loss_steps: list[Annotated[int, Field(ge=1)]] = Field(
        [100, 500, 1000], description="training steps at which the loss is reported (those some cell reached)")
    loss_window: int = Field(10, ge=1, description="a loss value is the mean of the steps ending at its step")
    final: int = Field(10, ge=1, description="last evaluations averaged for the final AUROC and accuracy")
    bootstrap_auroc: float = Field(0.9, gt=0, le=1, description="the AUROC that counts as bootstrapped")
    bootstrap_hold: int = Field(3, ge=0, description="evaluations after the first one that must stay at or above it")


class SimSpec(_Strict):
    """A recording `wvn sim` writes on first use into OUT/recordings/NAME (its held-out views beside it)."""

    seed: int = Field(0, ge=0, description="world layout and noise (wvn sim --seed)")
    duration: float = Field(60.0, gt=0, description="seconds of demonstration")
    size: str = Field("320x240", description="image WIDTHxHEIGHT")
    fps: float = Field(10.0, gt=0, description="camera frames per second")
    rate: float = Field(50.0, gt=0, description="states per second, a whole multiple of fps")
    speed: float = Field(1.0, gt=0, description="commanded forward speed, m/s")
    heldout: int = Field(24, ge=0, description="labelled unseen views, used as the recording's held-out set")


class StudySpec(_Strict):
    configs: dict[str, Any] = Field(min_length=1, description="name -> preset name, YAML path or inline config")
    seeds: list[Annotated[int, Field(ge=0)]] = Field(
        [0], min_length=1, description="distinct integers >= 0; each cell sets learning.seed")
    recordings: dict[str, Any] = Field(
        min_length=1, description="name -> recording folder or {sim: {...}}, or a list of folders")
    set: list[str] = Field([], description="KEY.PATH=VALUE overrides applied to every cell")
    heldout: dict[str, str] = Field({}, description="recording name -> folder holding images/ and labels/")
    report: ReportSpec = Field(default_factory=ReportSpec)

    @field_validator("seeds")
    @classmethod
    def _distinct(cls, seeds: list[int]) -> list[int]:
        if len(set(seeds)) < len(seeds):
            raise ValueError("seeds repeat")
        return seeds


@dataclass
class Cell:
    config: str
    recording: str
    seed: int
    identity: dict  # what the run in the folder must have been started with: config, recording, seed
    heldout: str | None

    @property
    def name(self) -> str:
        return f"{self.config}/{self.recording}/seed{self.seed}"

    def folder(self, out: Path) -> Path:
        return out / "cells" / self.config / self.recording / f"seed{self.seed}"


@dataclass
class Study:
    path: Path
    out: Path
    spec: StudySpec
    cells: list[Cell]
    recordings: dict[str, Path]
    sims: dict[str, SimSpec]  # recordings to simulate (into OUT/recordings/NAME) where not there yet
    starts: dict[str, float]  # first time of each recording: bootstrap times count from it


# --- loading: everything checked before anything runs ----------------------------------


def load_study(path: str | Path, out: str | Path | None = None) -> Study:
    """Read and check a STUDY.yaml; `out` defaults to runs/<its stem>."""
    path = Path(path)
    out = Path(out) if out is not None else Path("runs") / path.stem
    try:
        data = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"study '{path}' cannot be read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"study '{path}' is not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with configs:, seeds:, recordings: at the top, "
                          f"got {data!r}")
    if isinstance(data.get("recordings"), list):  # a list of folders: each is named after its folder
        folders = data["recordings"]
        names = [Path(str(f)).name for f in folders]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"{path}: recordings = {folders!r}: folders named {', '.join(twice)} twice; "
                              "expected distinct folder names, or a mapping of name -> folder")
        data = {**data, "recordings": dict(zip(names, folders))}
    spec = _validated(StudySpec, data, path)
    here = path.parent
    for key in ("configs", "recordings"):
        for name in getattr(spec, key):
            if not NAME.match(name):
                raise ConfigError(f"{path}: {key}: name {name!r}: expected letters, digits, '_', '-', '.' "
                                  "(it names a folder)")
    for item in spec.set:
        if item.partition("=")[0].strip() == "learning.seed":
            raise ConfigError(f"{path}: set: {item!r}: learning.seed is set per cell by seeds:; remove it from set:")
    recordings, sims, starts, heldouts = {}, {}, {}, {}
    for name, entry in spec.recordings.items():
        if isinstance(entry, dict) and list(entry) == ["sim"]:
            sims[name] = sim = _validated(SimSpec, entry["sim"] or {}, path, ("recordings", name, "sim"))
            recordings[name] = folder = out / "recordings" / name
            saved = folder / "sim.json"
            if saved.is_file() and json.loads(saved.read_text()) != sim.model_dump():
                raise ConfigError(f"{path}: recordings.{name}.sim = {sim.model_dump()}: {folder} was simulated "
                                  f"with {saved.read_text().strip()}; remove it or choose another --out")
            if sim.heldout:
                heldouts[name] = folder / HELDOUT
            continue
        if not isinstance(entry, str):
            raise ConfigError(f"{path}: recordings.{name} = {entry!r}: expected a recording folder or "
                              "{sim: {seed: 0, duration: 60, ...}}")
        recordings[name] = _here(here, entry)
        try:
            starts[name] = Recording(recordings[name], lenient=True).time_span()[0]
        except RecordingError as exc:
            raise ConfigError(f"{path}: recordings.{name} = {entry!r}: {exc}") from None
    for name, folder in spec.heldout.items():
        if name not in spec.recordings:
            raise ConfigError(f"{path}: heldout.{name}: no recording named {name!r}; "
                              f"recordings: {', '.join(spec.recordings)}")
        heldouts[name] = root = _here(here, folder)
        images = sorted((root / "images").glob("*")) if (root / "images").is_dir() else []
        if not (any(p.suffix.lower() in (".png", ".jpg", ".jpeg") for p in images) and (root / "labels").is_dir()):
            raise ConfigError(f"{path}: heldout.{name} = {folder!r}: expected a folder holding images/ (PNG or "
                              f"JPEG) and labels/ (as `wvn sim` writes in RECORDING/heldout), but {root} does not")
    cells = []
    for name, source in spec.configs.items():
        source = _source(here, source, f"{path}: configs.{name}")
        for seed in spec.seeds:
            try:
                config = load_config(source, [*spec.set, f"learning.seed={seed}"])
            except ConfigError as exc:
                raise ConfigError(f"{path}: configs.{name}: {exc}") from None
            for rec, folder in recordings.items():
                identity = {"config": json.loads(json.dumps(config.model_dump())),
                            "recording": str(folder.resolve()), "seed": seed}
                heldout = str(heldouts[rec].resolve()) if rec in heldouts else None
                cells.append(Cell(name, rec, seed, identity, heldout))
    return Study(path, out, spec, cells, recordings, sims, starts)


def simulate_missing(study: Study, echo=print) -> None:
    """Write the {sim: ...} recordings not there yet (whole or not at all) and note where each starts."""
    from ..data.sim import parse_size, simulate

    for name, sim in study.sims.items():
        folder = study.recordings[name]
        if not (folder / "sim.json").is_file():
            echo(f"simulating recording {name} ({sim.duration:g} s, seed {sim.seed}) -> {folder}")
            tmp = folder.with_name(f".{name}.tmp")
            shutil.rmtree(tmp, ignore_errors=True)
            params = sim.model_dump()
            try:
                simulate(tmp, **{**params, "size": parse_size(params["size"])})
            except InputError as exc:
                raise ConfigError(f"{study.path}: recordings.{name}.sim: {exc}") from None
            (tmp / "sim.json").write_text(json.dumps(params))
            os.replace(tmp, folder)
        study.starts[name] = Recording(folder, lenient=True).time_span()[0]


def _here(base: Path, path: str) -> Path:
    p = Path(path).expanduser()
    return p if p.is_absolute() else base / p


def _is_path(text: str) -> bool:
    return text.endswith((".yaml", ".yml")) or "/" in text


def _source(here: Path, source, where: str):
    """A config entry as load_config takes it; paths (also in an inline `extends`) relative to the study."""
    if isinstance(source, str):
        return str(_here(here, source)) if _is_path(source) else source
    if isinstance(source, dict):
        base = source.get("extends")
        return {**source, "extends": str(_here(here, base))} if isinstance(base, str) and _is_path(base) else source
    raise ConfigError(f"{where} = {source!r} ({type(source).__name__}): expected a preset name, a YAML path "
                      "or an inline config mapping")


def _validated(model: type[BaseModel], data, path: Path, prefix: tuple = ()):
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        problems = [_describe(err, model, prefix) for err in exc.errors()]
        if len(problems) > 1:
            problems = [f"{len(problems)} problems:"] + [f"({i}) {p}" for i, p in enumerate(problems, 1)]
        raise ConfigError(f"{path}: " + " ".join(problems)) from None


def _describe(err: ErrorDetails, model: type[BaseModel], prefix: tuple) -> str:
    loc = tuple(str(p) for p in err["loc"])
    owner: type[BaseModel] | None = model
    field = None
    for key in loc:  # the innermost field named by the location, and the model that holds it
        found = owner.model_fields.get(key) if owner is not None else None
        if found is None:
            break
        field = found
        owner = found.annotation if isinstance(found.annotation, type) and issubclass(found.annotation, BaseModel) \
            else None
    dotted = ".".join(prefix + loc)
    if err["type"] == "extra_forbidden":
        return f"unknown key '{dotted}'; valid keys: {', '.join(owner.model_fields if owner else ())}."
    expected = f"; expected {field.description}" if field is not None and field.description else ""
    if err["type"] == "missing":
        return f"missing key '{dotted}'{expected}."
    return f"{dotted} = {err.get('input')!r}: {err['msg'][0].lower() + err['msg'][1:]}{expected}."


# --- planning and running ----------------------------------------------------------------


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


def heldout_result(folder: Path, heldout: str) -> dict | None:
    """The cell's scores on the held-out views, if they were made from `heldout`."""
    try:
        result = json.loads((folder / "heldout.json").read_text())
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


def run_study(path: str | Path, out: str | Path | None = None, workers: int = 1, threads: int | None = None,
              echo=print) -> dict:
    """Run what is not done yet, then write the tables and the picture; returns counts and file paths."""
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
    failed = _run(todo, states, out, workers, threads, echo)
    files = write_results(study, out)
    echo(files["table"])
    echo("wrote: " + ", ".join(str(files[k]) for k in ("csv", "md", "cells", "curves")))
    for name, line in failed.items():
        echo(f"FAILED {name}: {line}")
    return {"cells": len(study.cells), "skipped": len(study.cells) - len(todo), "ran": len(todo),
            "failed": failed, "out": out, **files}


def _run(todo: list[Cell], states: dict, out: Path, workers: int, threads: int, echo) -> dict[str, str]:
    """Cells to `workers` worker processes, one cell at a time each; a worker that dies fails its cell only
    and the next cell gets a fresh one. Workers live in sessions of their own: Ctrl-C (or SIGTERM) reaches
    the study, which stops each running cell once with SIGTERM (the replay checkpoints: the next invocation
    resumes)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1",
           **{k: str(threads) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")}}
    pending = deque(todo)
    done: queue.Queue[tuple[Cell, int | str, float]] = queue.Queue()  # (cell, exit status or reason, seconds)
    live: set[subprocess.Popen] = set()
    lock, stopping = threading.Lock(), threading.Event()

    def serve() -> None:
        proc = None
        while True:
            with lock:
                if stopping.is_set() or not pending:
                    break
                cell = pending.popleft()
                if proc is None:
                    proc = subprocess.Popen([sys.executable, "-m", "wvn_plugins.runtime.study", str(threads)], env=env,
                                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                            start_new_session=True)
                    live.add(proc)
            assert proc.stdin is not None and proc.stdout is not None  # both are pipes
            begin = time.monotonic()
            try:
                folder = cell.folder(out)
                folder.mkdir(parents=True, exist_ok=True)
                (folder / CELL).write_text(json.dumps({**cell.identity, "heldout": cell.heldout}, indent=1))
                with open(folder / LOG, "a") as log:
                    log.write(f"--- {time.strftime('%Y-%m-%d %H:%M:%S')} {states[cell.name]}\n")
                proc.stdin.write(f"{folder}\n")
                proc.stdin.flush()
                answer = proc.stdout.readline().strip()
            except OSError as exc:  # a full disk, or the worker gone before it read the cell
                answer = "" if proc.poll() is not None else f"cannot prepare its folder: {exc}"
            rc: int | str
            if answer.lstrip("-").isdigit():
                rc = int(answer)
            elif answer:
                rc = answer
            else:  # the worker died with the cell
                with lock:
                    live.discard(proc)
                rc = f"its worker process died ({_exit(proc.wait())})"
                proc = None
            done.put((cell, rc, time.monotonic() - begin))
        if proc is not None:
            assert proc.stdin is not None
            proc.stdin.close()
            proc.wait()
            with lock:
                live.discard(proc)

    failed = {}
    servers = [threading.Thread(target=serve, daemon=True) for _ in range(min(workers, len(todo)))]
    for server in servers:
        server.start()
    try:
        with StopSignals() as signals:  # SIGTERM stops the study like Ctrl-C
            for k in range(1, len(todo) + 1):
                cell, rc, seconds = _next_done(done, servers, signals)
                folder = cell.folder(out)
                how = {"new": "done", "resume": "resumed, done", "heldout": "held-out views predicted"}[
                    states[cell.name]]
                if rc == 0:
                    echo(f"[{k}/{len(todo)}] {cell.name}: {how} in {seconds:.1f} s{_brief(folder)}")
                else:
                    why = rc if isinstance(rc, str) else f"exit status {rc}"
                    failed[cell.name] = f"{why}: {_last_line(folder / LOG)} (log: {folder / LOG})"
                    echo(f"[{k}/{len(todo)}] {cell.name}: FAILED after {seconds:.1f} s, {failed[cell.name]}")
    except KeyboardInterrupt:
        with lock:
            stopping.set()
            for proc in live:
                proc.terminate()
        for server in servers:
            server.join()
        raise
    for server in servers:
        server.join()
    return failed


def _next_done(done: queue.Queue, servers: list[threading.Thread], signals: StopSignals):
    """The next (cell, exit status or reason, seconds) a worker thread reports."""
    while True:
        try:
            return done.get(timeout=0.5)
        except queue.Empty:
            if signals.requested:
                raise KeyboardInterrupt from None
            if not any(server.is_alive() for server in servers):
                raise RuntimeError("every study worker thread stopped") from None


def _exit(rc: int) -> str:
    if rc < 0:
        try:
            return f"signal {signal.Signals(-rc).name}"
        except ValueError:
            return f"signal {-rc}"
    return f"exit status {rc}"


def _brief(folder: Path) -> str:
    metrics = finished_metrics(folder)
    if metrics is None:
        return ""
    ev = metrics.evaluation.auroc if metrics.evaluation else []
    return f" ({metrics.training.steps} steps" + (f", last AUROC {ev[-1]:.3f})" if ev else ")")


def _last_line(log: Path) -> str:
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines() if line.strip()]
    except OSError:
        return "no log"
    return lines[-1] if lines else "no output"


# --- the worker: one cell, in its own process --------------------------------------------


def _work(folder: Path, threads: int) -> int:
    import cv2
    import torch

    torch.set_num_threads(threads)  # a config's runtime.threads, if set, still wins
    cv2.setNumThreads(threads)
    from ..config import validate
    from ..core.errors import CheckpointError
    from ..plugin.registry import get_registry
    from .predict import predict_folder
    from .replay import resume_replay, run_replay

    cell = json.loads((folder / CELL).read_text())
    if finished_metrics(folder) is None:
        metrics = None
        if (folder / CHECKPOINT).is_file():
            try:
                metrics = resume_replay(folder, progress=False)
            except CheckpointError as exc:
                print(f"cannot resume ({exc}); starting afresh")
        if metrics is None:
            config = validate(cell["config"], str(folder / CELL), get_registry())
            metrics = run_replay(config, cell["recording"], folder, progress=False)
        if not metrics["finished"]:
            print("interrupted; the next invocation resumes from the checkpoint")
            return 130
    if cell["heldout"]:
        heldout = Path(cell["heldout"])
        result = predict_folder(folder / MODEL, heldout / "images", folder / HELDOUT, labels=heldout / "labels",
                                progress=False)
        keep = {k: result[k] for k in ("images", "auroc", "accuracy", "labelled_pixels")}
        (folder / "heldout.json").write_text(json.dumps({"heldout": cell["heldout"], **keep}, indent=1))
        print(f"held-out: {result['images']} images, AUROC {result['auroc']}, accuracy {result['accuracy']}")
    return 0


# --- results -----------------------------------------------------------------------------


def cell_values(metrics: RunMetrics, t0: float, report: ReportSpec,
                heldout: dict | None = None) -> dict[str, float | None]:
    """One cell's numbers, each None where its run has none (docs/studies.md defines them)."""
    tr, ev = metrics.training, metrics.evaluation
    steps, loss = tr.step, tr.loss_total
    auroc = ev.auroc if ev else []
    accuracy = [a for a in (ev.accuracy if ev else []) if a is not None]
    values = {"auroc": _mean(auroc[-report.final:]), "accuracy": _mean(accuracy[-report.final:]),
              "bootstrap_s": None}
    for i in range(len(auroc) - report.bootstrap_hold):
        if all(a >= report.bootstrap_auroc for a in auroc[i:i + report.bootstrap_hold + 1]):
            values["bootstrap_s"] = ev.t[i] - t0 if ev else None
            break
    for s in report.loss_steps:
        i = bisect_right(steps, s)
        values[f"loss_{s}"] = _mean(loss[max(0, i - report.loss_window):i]) if i and steps[i - 1] == s else None
    values["loss_final"] = _mean(loss[-report.loss_window:])
    values["steps"] = float(tr.steps)
    frames = metrics.frames.processed if metrics.frames else 0
    values["ms_per_frame"] = 1000 * metrics.throughput.wall_s / frames if frames else None
    values["heldout_auroc"] = heldout.get("auroc") if heldout else None
    values["heldout_accuracy"] = heldout.get("accuracy") if heldout else None
    return values


def _mean(values) -> float | None:
    return statistics.fmean(values) if len(values) else None


def _columns(report: ReportSpec) -> list[tuple[str, str, str]]:
    """(key, Markdown header, number format)."""
    return [("auroc", "AUROC", ".3f"), ("accuracy", "accuracy", ".3f"), ("bootstrap_s", "bootstrap [s]", ".1f"),
            *[(f"loss_{s}", f"loss @{s}", ".3g") for s in report.loss_steps], ("loss_final", "final loss", ".3g"),
            ("steps", "steps", ".0f"), ("ms_per_frame", "ms/frame", ".1f"),
            ("heldout_auroc", "held-out AUROC", ".3f"), ("heldout_accuracy", "held-out accuracy", ".3f")]


def write_results(study: Study, out: Path) -> dict:
    """study.csv and study.md (a row per config), cells.csv (a row per cell), loss_curves.png."""
    out.mkdir(parents=True, exist_ok=True)
    report = study.spec.report
    rows = []
    curves: dict[str, dict[str, list[list[float]]]] = {}  # recording -> config -> loss per step of each seed
    for cell in study.cells:
        folder = cell.folder(out)
        metrics = finished_metrics(folder)
        heldout = heldout_result(folder, cell.heldout) if cell.heldout else None
        ok = metrics is not None and (cell.heldout is None or heldout is not None)
        values = cell_values(metrics, study.starts[cell.recording], report, heldout) if metrics and ok else {}
        rows.append((cell, ok, values))
        if metrics and ok and metrics.training.loss_total:
            curves.setdefault(cell.recording, {}).setdefault(cell.config, []).append(metrics.training.loss_total)
    columns = [c for c in _columns(report) if any(v.get(c[0]) is not None for _, _, v in rows)]
    with open(out / "cells.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["config", "recording", "seed", "status", "folder", *(k for k, _, _ in columns)])
        for cell, ok, values in rows:
            writer.writerow([cell.config, cell.recording, cell.seed, "ok" if ok else "failed",
                             cell.folder(out).relative_to(out), *(_csv(values.get(k)) for k, _, _ in columns)])
    header = ["config", "cells ok"] + [h for _, h, _ in columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    with open(out / "study.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["config", "cells", "ok", *(f"{k}_{s}" for k, _, _ in columns for s in ("mean", "std")),
                         "bootstrapped"])
        for name in study.spec.configs:
            mine = [values for cell, ok, values in rows if cell.config == name and ok]
            total = sum(cell.config == name for cell, _, _ in rows)
            stats = {k: _stats([x for v in mine if (x := v[k]) is not None]) for k, _, _ in columns}
            labelled = sum(v["auroc"] is not None for v in mine)
            reached = sum(v["bootstrap_s"] is not None for v in mine)
            writer.writerow([name, total, len(mine), *(_csv(x) for k, _, _ in columns for x in stats[k]), reached])
            cells = [_cell(stats[k], fmt) + (f" ({reached}/{labelled})" if k == "bootstrap_s" and labelled else "")
                     for k, _, fmt in columns]
            lines.append("| " + " | ".join([name, f"{len(mine)}/{total}", *cells]) + " |")
    table = "\n".join(lines)
    caption = (f"Mean ± std (n-1) over seeds and recordings of the cells that finished. AUROC, accuracy: mean of "
               f"the last {report.final} evaluations against the recording's labels; bootstrap: recording seconds "
               f"until the AUROC reached {report.bootstrap_auroc} and stayed there for {report.bootstrap_hold} more "
               f"evaluations (cells that got there / cells with labels); loss @N: mean total loss of the "
               f"{report.loss_window} steps ending at step N; ms/frame: wall time per processed frame, all included.")
    (out / "study.md").write_text(f"# Study {study.path.name}\n\n{table}\n\n{caption}\n")
    save_loss_curves(out / "loss_curves.png", curves, report.loss_window)
    return {"csv": out / "study.csv", "md": out / "study.md", "cells": out / "cells.csv",
            "curves": out / "loss_curves.png", "table": table}


def _stats(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return statistics.fmean(values), (statistics.stdev(values) if len(values) > 1 else None)


def _csv(value) -> str:
    return "" if value is None else repr(float(value))


def _cell(stats: tuple, fmt: str) -> str:
    mean, std = stats
    if mean is None:
        return "-"
    return f"{mean:{fmt}}" + (f" ± {std:{fmt}}" if std is not None else "")


def smooth(loss, window: int):
    """Trailing mean over `window` steps: the value at step N is the table's loss @N."""
    import numpy as np

    c = np.concatenate([[0.0], np.cumsum(loss, dtype=np.float64)])
    i = np.arange(1, len(loss) + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def save_loss_curves(path: Path, curves: dict[str, dict[str, list]], window: int) -> None:
    """Paper Fig. 11: per recording, the total loss of each config, mean and 2 sigma over its seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(curves) or ["(no finished cell)"]
    fig, axes = plt.subplots(1, len(names), figsize=(6 * len(names), 4), squeeze=False)
    for ax, recording in zip(axes[0], names):
        lowest = math.inf
        for k, (config, runs) in enumerate(curves.get(recording, {}).items()):
            n = min(map(len, runs))  # steps every seed reached
            smoothed = np.stack([smooth(r, window)[:n] for r in runs])
            mean, x = smoothed.mean(0), np.arange(1, n + 1)
            colour = f"C{k}"
            ax.plot(x, mean, colour, lw=1.2, label=f"{config} ({len(runs)} runs)")
            if len(runs) > 1:
                sigma = smoothed.std(0, ddof=1)
                ax.fill_between(x, np.maximum(mean - 2 * sigma, 1e-12), mean + 2 * sigma, color=colour, alpha=0.2,
                                lw=0)
            lowest = min(lowest, float(smoothed.min()))
        if math.isfinite(lowest) and lowest > 0:
            ax.set_ylim(bottom=lowest / 2)
            ax.legend(fontsize=8)
        ax.set(title=f"{recording}: total loss, mean ± 2σ over seeds", xlabel="training step",
               ylabel=f"loss (mean of last {window} steps)", yscale="log")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _serve(threads: int) -> None:
    """A worker process: cell folders come in on stdin, one exit status per cell goes out on stdout;
    everything a cell prints (tracebacks included) goes to its log.txt."""
    import traceback

    from ..core.errors import WvnError

    answers = os.fdopen(os.dup(1), "w")
    quiet = os.open(os.devnull, os.O_WRONLY)
    os.dup2(quiet, 1)  # nothing else may write into the answers
    for line in sys.stdin:
        folder = Path(line.strip())
        with open(folder / LOG, "a") as log:
            os.dup2(log.fileno(), 1)
            os.dup2(log.fileno(), 2)
            try:
                rc = _work(folder, threads)
            except WvnError as exc:
                print(f"error: {exc}")
                rc = 2
            except Exception:  # noqa: BLE001  (any bug fails this cell only; the traceback is in its log)
                traceback.print_exc()
                rc = 1
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(quiet, 1)
            os.dup2(quiet, 2)
        answers.write(f"{rc}\n")
        answers.flush()


if __name__ == "__main__":  # python -m wvn_plugins.runtime.study THREADS: a worker of `wvn study`
    _serve(int(sys.argv[1]))
