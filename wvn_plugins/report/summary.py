"""The few lines a run prints at its end, read from its metrics (both runtimes)."""

from __future__ import annotations

import statistics
from collections.abc import Sequence
from pathlib import Path

from ..core.files import CURVES, METRICS, MODEL, OVERLAYS
from .metrics import RunMetrics


def loss_line(metrics: RunMetrics, last: int = 50) -> str:
    """The mean losses of the last steps, the total as the weighted sum of its components it is."""
    tr, learning = metrics.training, metrics.config.get("learning", {})
    mean = {name: statistics.fmean(values[-last:]) for name, values in
            (("total", tr.loss_total), ("trav", tr.loss_trav), ("reco", tr.loss_reco))}
    return (f"loss (mean of last {min(last, len(tr.loss_total))} steps): total {mean['total']:.4g} = "
            f"w_trav {learning.get('w_trav', '?')} x trav {mean['trav']:.4g} + "
            f"w_reco {learning.get('w_reco', '?')} x reco {mean['reco']:.4g}")


def summary(metrics: RunMetrics, out: Path, also: Sequence[str] = ()) -> str:
    """`also`: further files the run wrote (an observer's .rrd, report.html), listed on the "wrote:" line."""
    f, m, tr, t = metrics.frames, metrics.mission, metrics.training, metrics.timings_ms
    skipped = ", ".join(f"{n} {k}" for k, n in sorted(metrics.skipped.items()))
    live = metrics.runtime == "live"
    if f is None:
        lines = [f"{metrics.stopped_by}: the feature process's counts were lost"]
    elif live:
        cams = ", ".join(f"{name} {c.get('processed', 0)}/{c.get('received', 0)}"
                         for name, c in (f.per_camera or {}).items())
        lines = [f"{metrics.stopped_by}: {f.seen} frames received, {f.processed} processed ({cams}), "
                 f"{f.sent_to_learner} sent to the learner" + (f"; skipped {skipped}" if skipped else "")]
    else:
        lines = [f"{'interrupted' if metrics.interrupted else 'finished'}: {f.seen} frames seen, "
                 f"{f.processed} processed, {f.inferred} inferred" + (f"; skipped {skipped}" if skipped else "")]
    nodes = "?" if m.nodes is None else m.nodes
    valid = "?" if m.valid_nodes is None else m.valid_nodes
    lines.append(f"mission: {nodes} nodes, {valid} valid; {tr.steps} training steps; "
                 + (f"{metrics.weight_syncs} weight hand-overs; " if live else "")
                 + f"threshold {metrics.threshold:.3f}"
                 + (f" (unchanged by {tr.threshold_unchanged_steps} steps whose batches held one class only)"
                    if tr.threshold_unchanged_steps and not live else ""))
    if tr.loss_total and not live:
        lines.append(loss_line(metrics))
    if metrics.evaluation is not None:
        last = metrics.evaluation.last10
        lines.append(f"against labels (last 10 labelled frames): AUROC {last['auroc']:.3f}, "
                     f"accuracy at threshold {last['accuracy']:.3f}")
    stages = ("frame", "backbone", "subsampler", "inference", "training_step") if live else \
        ("backbone", "subsampler", "pooling", "inference", "training_step")
    per = ", ".join(f"{k} {t[k].median:.1f}" for k in stages if k in t)
    fps, wall = metrics.throughput.frames_per_s, metrics.throughput.wall_s
    if live:
        sps = metrics.throughput.training_steps_per_s
        lines.append(f"speed: {fps or 0:.2f} frames/s, {sps or 0:.2f} training steps/s over {wall:.1f} s; "
                     f"median ms: {per}")
    else:
        lines.append(f"speed: {fps:.2f} frames/s over {wall:.1f} s; median ms: {per}" if fps
                     else "speed: no frame processed")
    lines.append(f"wrote: {out / MODEL}, {out / METRICS}, {out / CURVES}"
                 + (f", {out / OVERLAYS}/" if (out / OVERLAYS).is_dir() else "") + "".join(f", {p}" for p in also))
    if not metrics.finished and not live:
        lines.append(f"resume with: wvn run --resume {out}")
    return "\n".join(lines)
