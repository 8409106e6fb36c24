"""Quality of a preset on simulated demonstrations: AUROC on unseen views and the mud.

    .venv/bin/python benchmarks/quality.py [--seeds 0 1 2 3 4] [--durations 30 60 120]
        [--config offline] [--set KEY=VALUE ...] [--keep DIR]
    from benchmarks.quality import main; rows = main(seeds=[0], durations=[60])

Per seed and duration: `wvn sim` writes a demonstration of that many seconds (its world
is laid out for a drive of that length, so every demonstration crosses the mud once)
with 24 held-out views from poses the drive never had; the preset learns online on the
replay, and the final model predicts the held-out views. Reported:

- auroc: over the held-out views' labelled pixels (the `wvn predict --labels` number);
- accuracy: at the model's self-chosen threshold, same pixels;
- mud_below: of the held-out pixels whose class is mud, the fraction predicted below the
  threshold (untraversable); the mud counts as "below" when mud_below >= 0.5, i.e. the
  median mud pixel is below the threshold;
- per class (path, grass, tall_grass, mud, trunk, bush, wall): the median predicted
  traversability of its held-out pixels, in the returned rows (`median_<class>`).

Target (issue #6): AUROC >= 0.95 after 60 s on every seed, and the mud below the threshold.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from wvn_plugins.config import load_config
from wvn_plugins.runtime.demo import heldout_by_class
from wvn_plugins.runtime.predict import predict_folder
from wvn_plugins.runtime.replay import run_replay
from wvn_plugins.data.sim import CLASS_NAMES, MUD, SKY, simulate


def evaluate(seed: int, duration: int, work: Path, config: str = "offline", overrides=()) -> dict:
    """Simulate, learn on the replay, predict the held-out views; one row."""
    name = f"seed{seed}_{duration}s"
    recording = simulate(work / name / "recording", seed=seed, duration=duration)
    began = time.monotonic()
    metrics = run_replay(load_config(config, list(overrides)), recording, work / name / "run", progress=False)
    replay_s = time.monotonic() - began
    result = predict_folder(work / name / "run/model.pt", recording / "heldout/images", work / name / "predict",
                            labels=recording / "heldout/labels", progress=False)
    by_class = heldout_by_class(work / name / "predict", recording / "heldout")
    threshold = result["threshold"]
    mud = by_class.get(MUD, np.zeros(0))
    row = {"seed": seed, "duration": duration, "auroc": result["auroc"], "accuracy": result["accuracy"],
           "threshold": threshold, "mud_below": float(np.mean(mud < threshold)) if mud.size else None,
           "mud_pixels": int(mud.size), "steps": metrics["training"]["steps"],
           "replay_s": replay_s}
    for c, name in enumerate(CLASS_NAMES):
        if c != SKY:
            row[f"median_{name}"] = float(np.median(by_class[c])) if c in by_class else None
    return row


def table(rows: list[dict]) -> str:
    lines = ["| seed | demo s | AUROC | accuracy | threshold | mud below | mud median | path median | steps |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['duration']:g} | {r['auroc']:.3f} | {r['accuracy']:.3f} | "
                     f"{r['threshold']:.3f} | {r['mud_below']:.2f} | {r['median_mud']:.3f} | "
                     f"{r['median_path']:.3f} | {r['steps']} |")
    for duration in sorted({r["duration"] for r in rows}):
        sel = [r for r in rows if r["duration"] == duration]
        lines.append(f"| all | {duration:g} | min {min(r['auroc'] for r in sel):.3f} | "
                     f"min {min(r['accuracy'] for r in sel):.3f} | | "
                     f"{sum(r['mud_below'] >= 0.5 for r in sel)}/{len(sel)} >= 0.5 | | | |")
    return "\n".join(lines)


def main(seeds=(0, 1, 2, 3, 4), durations=(30, 60, 120), config: str = "offline", overrides=(),
         keep: str | None = None) -> list[dict]:
    """One row per seed and duration; `keep`: write everything into this (new) folder."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(keep or tmp)
        for seed in seeds:
            for duration in durations:
                rows.append(evaluate(seed, int(duration), work, config, overrides))
                print(f"seed {seed}, {duration:g} s: AUROC {rows[-1]['auroc']:.3f}, mud below "
                      f"{rows[-1]['mud_below']:.2f} ({rows[-1]['replay_s']:.0f} s replay)", file=sys.stderr)
    print(table(rows))
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--durations", type=int, nargs="+", default=[30, 60, 120], help="seconds of demonstration")
    parser.add_argument("--config", default="offline", help="preset name or YAML file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--keep", help="write everything here (a new folder) instead of a temporary one")
    args = parser.parse_args()
    main(args.seeds, args.durations, args.config, args.overrides, args.keep)
