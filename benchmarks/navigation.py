"""The closed loop against its baselines: the same worlds, seeds and goals for learned, geometry and oracle.

    .venv/bin/python benchmarks/navigation.py [--worlds park photo ...] [--seeds 0 1 2 3 4] [--goals 4]
        [--teach 60] [--size 320x240] [--config offline] [--json FILE] [--keep DIR] [--picture FILE]
    .venv/bin/python benchmarks/navigation.py --tabulate DIR   # the table of the runs kept in DIR

Per world and seed, `wvn navigate CONFIG --world W --seed S --baseline B` runs for each
baseline (docs/navigation.md) on the same goals. Per baseline it reports the share of goals
reached, the seconds spent on low-traction ground (mud, bog), the collisions, the path
length relative to the oracle's on the goals both reached, and the time of mapping +
planning + following per camera frame (mean and p95, ms, this process on one core).
The world families are those of benchmarks/quality.py: park, meadow (dev), photo, forest (test).

Targets (issue 17): learned >= 90 % of goals reached, >= 70 % less time in mud than
geometry, no more collisions than geometry, path length within 1.2 x the oracle's;
mapping + planning + following <= 20 ms per camera frame.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

BASELINES = ("learned", "geometry", "oracle")


def run_one(world: str, seed: int, baseline: str, work: Path, goals: int, teach: float, size: tuple[int, int],
            config: str) -> dict:
    from wvn_plugins.config import load_config
    from wvn_plugins.runtime.navigate import navigate

    started = time.monotonic()
    metrics = navigate(load_config(config), work / f"{world}_{seed}_{baseline}", world=world, seed=seed,
                       baseline=baseline, count=goals, teach=teach, size=size, progress=False)
    metrics["wall_s"] = time.monotonic() - started
    return metrics


def table(runs: list[dict]) -> list[dict]:
    """One row per world and baseline over its seeds."""
    rows = []
    by_key: dict[tuple, dict] = {(r["world"], r["seed"], r["baseline"]): r for r in runs}
    for world in dict.fromkeys(r["world"] for r in runs):
        for baseline in BASELINES:
            mine = [r for r in runs if r["world"] == world and r["baseline"] == baseline]
            if not mine:
                continue
            goals = [g for r in mine for g in r["goals"]]
            ratios = []
            for r in mine:
                oracle = by_key.get((world, r["seed"], "oracle"))
                if oracle is None:
                    continue
                for g, o in zip(r["goals"], oracle["goals"]):
                    if g["status"] == "reached" and o["status"] == "reached" and o["path_length_m"] > 0:
                        ratios.append(g["path_length_m"] / o["path_length_m"])
            loops = np.concatenate([np.asarray(r["loop_ms"]) for r in mine]) if mine else np.zeros(0)
            rows.append({"world": world, "baseline": baseline, "seeds": sorted(r["seed"] for r in mine),
                         "goals": len(goals), "success": float(np.mean([g["status"] == "reached" for g in goals])),
                         "mud_s": float(sum(g["mud_s"] for g in goals)),
                         "collisions": int(sum(g["collisions"] for g in goals)),
                         "path_ratio": float(np.mean(ratios)) if ratios else None,
                         "loop_ms_mean": float(loops.mean()) if len(loops) else None,
                         "loop_ms_p95": float(np.percentile(loops, 95)) if len(loops) else None})
    return rows


def markdown(rows: list[dict]) -> str:
    lines = ["| world | baseline | seeds | goals | reached | s in mud | collisions | path / oracle | "
             "map+plan+follow ms/frame (mean, p95) |", "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        ratio = "-" if r["path_ratio"] is None else f"{r['path_ratio']:.2f}"
        lines.append(f"| {r['world']} | {r['baseline']} | {','.join(map(str, r['seeds']))} | {r['goals']} | "
                     f"{100 * r['success']:.0f} % | {r['mud_s']:.1f} | {r['collisions']} | {ratio} | "
                     f"{r['loop_ms_mean']:.1f}, {r['loop_ms_p95']:.1f} |")
    return "\n".join(lines)


def main(worlds=("park",), seeds=(0,), goals: int = 4, teach: float = 60.0, size=(320, 240), config: str = "offline",
         keep: Path | None = None, picture: Path | None = None) -> list[dict]:
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="wvn-nav-"))
    work.mkdir(parents=True, exist_ok=True)
    runs = []
    try:
        for world in worlds:
            for seed in seeds:
                for baseline in BASELINES:
                    m = run_one(world, seed, baseline, work, goals, teach, size, config)
                    s = m["summary"]
                    m["loop_ms"] = _loop(work / f"{world}_{seed}_{baseline}")
                    print(f"{world} seed {seed} {baseline:<8} {s['reached']}/{s['goals']} reached, {s['mud_s']:5.1f} s "
                          f"in mud, {s['collisions']} collisions, {s['path_length_m']:6.1f} m, "
                          f"loop {m['timings_ms']['loop']['mean']:.1f} ms, {m['wall_s']:.0f} s", flush=True)
                    runs.append(m)
        if picture:
            shutil.copy(work / f"{worlds[0]}_{seeds[0]}_learned" / "goal_01.png", picture)
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    rows = table(runs)
    print(markdown(rows))
    return rows


def tabulate(folder: Path) -> list[dict]:
    """The table of the runs a --keep folder holds (each with its metrics.json and state.npz)."""
    runs = []
    for run in sorted(p for p in Path(folder).iterdir() if (p / "metrics.json").is_file() and (p / "state.npz").is_file()):
        metrics = json.loads((run / "metrics.json").read_text())
        metrics["loop_ms"] = _loop(run)
        runs.append(metrics)
    rows = table(runs)
    print(markdown(rows))
    return rows


def _loop(folder: Path) -> list[float]:
    """The per-frame times of mapping + planning + following of one run (its state.npz keeps them all)."""
    with np.load(folder / "state.npz") as state:
        return json.loads(str(state["timings"]))["loop"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", nargs="+", default=["park"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--goals", type=int, default=4)
    parser.add_argument("--teach", type=float, default=60.0)
    parser.add_argument("--size", default="320x240")
    parser.add_argument("--config", default="offline")
    parser.add_argument("--json", type=Path)
    parser.add_argument("--keep", type=Path)
    parser.add_argument("--picture", type=Path)
    parser.add_argument("--tabulate", type=Path, metavar="DIR", help="only print the table of the runs kept in DIR")
    args = parser.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    result = tabulate(args.tabulate) if args.tabulate else main(args.worlds, args.seeds, args.goals, args.teach, (w, h),
                                                                 args.config, args.keep, args.picture)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
