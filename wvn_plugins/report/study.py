"""A study's results: one row of numbers per cell, tables per config, the loss curves (docs/studies.md).

`write_tables` writes study.csv and study.md (a row per config), cells.csv (a row per
cell) and loss_curves.png from the cells' metrics; it knows nothing of how the cells
ran. The numbers are defined in docs/studies.md, "The numbers".
"""

from __future__ import annotations

import csv
import math
import statistics
from bisect import bisect_right
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from .metrics import RunMetrics


class ReportSpec(BaseModel):
    """The `report:` section of a STUDY.yaml: how the tables summarise the cells."""

    model_config = ConfigDict(strict=True, extra="forbid")

    loss_steps: list[Annotated[int, Field(ge=1)]] = Field(
        [100, 500, 1000], description="training steps at which the loss is reported (those some cell reached)")
    loss_window: int = Field(10, ge=1, description="a loss value is the mean of the steps ending at its step")
    final: int = Field(10, ge=1, description="last evaluations averaged for the final AUROC and accuracy")
    bootstrap_auroc: float = Field(0.9, gt=0, le=1, description="the AUROC that counts as bootstrapped")
    bootstrap_hold: int = Field(3, ge=0, description="evaluations after the first one that must stay at or above it")


@dataclass(frozen=True)
class CellResult:
    """What one cell of the study left."""

    config: str
    recording: str
    seed: int
    folder: Path  # relative to the study's output folder
    metrics: RunMetrics | None  # None: the cell has not finished (or its held-out views are not predicted)
    heldout: dict | None  # its scores on the held-out views
    start: float  # the recording's first time: bootstrap times count from it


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


def column_names(report: ReportSpec) -> dict[str, str]:
    """What the table and the per-cell lines call each number: the frame scores against the recording's labels
    are named apart from the held-out views' ("AUROC (last 10)" beside "held-out AUROC")."""
    return {key: header for key, header, _ in _columns(report)}


def _columns(report: ReportSpec) -> list[tuple[str, str, str]]:
    """(key, Markdown header, number format)."""
    last = f"(last {report.final})"
    return [("auroc", f"AUROC {last}", ".3f"), ("accuracy", f"accuracy {last}", ".3f"),
            ("bootstrap_s", "bootstrap [s]", ".1f"),
            *[(f"loss_{s}", f"loss @{s}", ".3g") for s in report.loss_steps], ("loss_final", "final loss", ".3g"),
            ("steps", "steps", ".0f"), ("ms_per_frame", "ms/frame", ".1f"),
            ("heldout_auroc", "held-out AUROC", ".3f"), ("heldout_accuracy", "held-out accuracy", ".3f")]


def write_tables(out: Path, title: str, configs: list[str], cells: list[CellResult], report: ReportSpec) -> dict:
    """study.csv and study.md (a row per config, in the order of `configs`), cells.csv (a row per cell),
    loss_curves.png; returns their paths and the Markdown table."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    curves: dict[str, dict[str, list[list[float]]]] = {}  # recording -> config -> loss per step of each seed
    for cell in cells:
        metrics = cell.metrics
        values = cell_values(metrics, cell.start, report, cell.heldout) if metrics else {}
        rows.append((cell, metrics is not None, values))
        if metrics and metrics.training.loss_total:
            curves.setdefault(cell.recording, {}).setdefault(cell.config, []).append(metrics.training.loss_total)
    columns = [c for c in _columns(report) if any(v.get(c[0]) is not None for _, _, v in rows)]
    with open(out / "cells.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["config", "recording", "seed", "status", "folder", *(k for k, _, _ in columns)])
        for cell, ok, values in rows:
            writer.writerow([cell.config, cell.recording, cell.seed, "ok" if ok else "failed",
                             cell.folder, *(_csv(values.get(k)) for k, _, _ in columns)])
    header = ["config", "cells ok"] + [h for _, h, _ in columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    with open(out / "study.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["config", "cells", "ok", *(f"{k}_{s}" for k, _, _ in columns for s in ("mean", "std")),
                         "bootstrapped"])
        for name in configs:
            mine = [values for cell, ok, values in rows if cell.config == name and ok]
            total = sum(cell.config == name for cell, _, _ in rows)
            stats = {k: _stats([x for v in mine if (x := v[k]) is not None]) for k, _, _ in columns}
            labelled = sum(v["auroc"] is not None for v in mine)
            reached = sum(v["bootstrap_s"] is not None for v in mine)
            writer.writerow([name, total, len(mine), *(_csv(x) for k, _, _ in columns for x in stats[k]), reached])
            row = [_cell(stats[k], fmt) + (f" ({reached}/{labelled})" if k == "bootstrap_s" and labelled else "")
                   for k, _, fmt in columns]
            lines.append("| " + " | ".join([name, f"{len(mine)}/{total}", *row]) + " |")
    table = "\n".join(lines)
    caption = (f"Mean ± std (n-1) over seeds and recordings of the cells that finished. AUROC, accuracy (last "
               f"{report.final}): mean of the last {report.final} evaluations against the recording's labels; "
               f"bootstrap: recording seconds "
               f"until the AUROC reached {report.bootstrap_auroc} and stayed there for {report.bootstrap_hold} more "
               f"evaluations (cells that got there / cells with labels); loss @N: mean total loss of the "
               f"{report.loss_window} steps ending at step N; ms/frame: wall time per processed frame, all included.")
    (out / "study.md").write_text(f"# Study {title}\n\n{table}\n\n{caption}\n")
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


def save_loss_curves(path: Path, curves: dict[str, dict[str, list[list[float]]]], window: int) -> None:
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
