"""The closed loop against its baselines: the same worlds, seeds and goals for learned, geometry and oracle.

    .venv/bin/python benchmarks/navigation.py [--worlds park photo ...] [--seeds 0 1 2 3 4] [--goals 4]
        [--teach 60] [--size 320x240] [--config offline] [--json FILE] [--keep DIR [--reuse]] [--picture FILE]
    .venv/bin/python benchmarks/navigation.py --tabulate DIR   # the table of the runs kept in DIR
    .venv/bin/python benchmarks/navigation.py --planner-cost [astar dwa]   # CPU ms of a plan, on the same maps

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
WORLDS = ("park", "meadow", "photo", "forest")  # dev, then test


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
    for world in sorted(dict.fromkeys(r["world"] for r in runs), key=WORLDS.index):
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
         keep: Path | None = None, picture: Path | None = None, partial: Path | None = None,
         reuse: bool = False) -> list[dict]:
    """Seeds outermost, so that a run cut short has covered every world; after each run the table so far
    goes to `partial` (JSON) when given. With `reuse`, a run that `keep` already holds finished with these
    goals, demonstration and camera is read back instead of run again."""
    work = Path(keep) if keep else Path(tempfile.mkdtemp(prefix="wvn-nav-"))
    work.mkdir(parents=True, exist_ok=True)
    runs = []
    try:
        for seed in seeds:
            for world in worlds:
                for baseline in BASELINES:
                    m = _finished(work / f"{world}_{seed}_{baseline}", goals, teach, size, config) if reuse else None
                    m = m or run_one(world, seed, baseline, work, goals, teach, size, config)
                    s = m["summary"]
                    m["loop_ms"] = _loop(work / f"{world}_{seed}_{baseline}")
                    print(f"{world} seed {seed} {baseline:<8} {s['reached']}/{s['goals']} reached, {s['mud_s']:5.1f} s "
                          f"in mud, {s['collisions']} collisions, {s['path_length_m']:6.1f} m, "
                          f"loop {m['timings_ms']['loop']['mean']:.1f} ms, "
                          f"{'reused' if m.get('reused') else format(m['wall_s'], '.0f') + ' s'}", flush=True)
                    runs.append(m)
                    if partial:
                        partial.write_text(json.dumps(table(runs), indent=1))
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


def planner_cost(world: str = "park", seed: int = 0, planners=("astar", "dwa"), views: int = 40,
                 size=(320, 240), teach: float = 45.0) -> list[dict]:
    """CPU time of one plan of each planner on the same maps, poses and goals, taken in turn (so that the machine's
    load falls on each alike): `local_grid` fed the oracle's pixels along the demonstration route, a plan from
    each of `views` poses on it to the run's first goal. CPU time of this thread, not wall time."""
    from wvn_plugins.data import sim
    from wvn_plugins.data.worlds import family
    from wvn_plugins.plugin.registry import get_registry
    from wvn_plugins.runtime.navigate import Scene, make_goals
    from wvn_builtins.mappers.grid import LocalGrid

    scene = Scene.make(world, seed, teach)
    route = scene.world.route
    goal = make_goals(scene, tuple(route[0, :2]), 1, seed)[0]
    camera, mapper = sim.front_camera(*size), LocalGrid()
    table = np.nan_to_num(sim.traction_table(world), nan=1.0)
    chosen = {name: get_registry().get("planner", name).cls() for name in planners}
    spent: dict[str, list[float]] = {name: [] for name in planners}
    for k, (x, y, yaw) in enumerate(route[np.linspace(0, len(route) // 2, views).astype(int)]):
        pose = sim.base_pose(x, y, yaw)
        _, _, classes, depth = sim.render(scene.world, camera, pose @ camera.T_base_camera, None, float(k), with_depth=True)
        trav = np.where(np.isin(classes, family(world).obstacles), 0.0, np.clip(table[classes], 0, 1)).astype(np.float32)
        mapper.update(float(k), pose, camera, trav, (classes != sim.SKY).astype(np.float32), depth)
        grid = mapper.map(float(k), (x, y, yaw))
        for name, planner in chosen.items():
            begun = time.thread_time()
            planner.plan(grid, (x, y, yaw), goal)
            spent[name].append((time.thread_time() - begun) * 1000)
    rows = [{"planner": name, "world": world, "seed": seed, "plans": len(ms), "cpu_ms_mean": float(np.mean(ms)),
             "cpu_ms_p95": float(np.percentile(ms, 95))} for name, ms in spent.items()]
    for r in rows:
        print(f"{r['planner']:<8} {r['plans']} plans on the {world} seed {seed} route: {r['cpu_ms_mean']:.1f} ms CPU mean, "
              f"{r['cpu_ms_p95']:.1f} ms p95")
    return rows


def _finished(folder: Path, goals: int, teach: float, size, config: str) -> dict | None:
    """The metrics of a finished run in `folder` made with these settings and this config, or None."""
    from wvn_plugins.config import load_config

    try:
        metrics = json.loads((folder / "metrics.json").read_text())
        invocation = json.loads((folder / "navigate.json").read_text())
    except (OSError, ValueError):
        return None
    same = (len(invocation.get("goals", ())) == goals and invocation.get("teach") == teach
            and list(invocation.get("size", ())) == list(size)
            and _within(invocation.get("config"), json.loads(json.dumps(load_config(config).model_dump(mode="json")))))
    return {**metrics, "reused": True} if metrics.get("finished") and same else None


def _within(saved, now) -> bool:
    """Whether every setting of a saved config has its value in `now`; keys added since (a saved run predates them,
    so it ran with what their default keeps) are not asked for."""
    if isinstance(saved, dict) and isinstance(now, dict):
        return all(k in now and _within(v, now[k]) for k, v in saved.items())
    return saved == now


def _loop(folder: Path) -> list[float]:
    """The per-frame times of mapping + planning + following of one run (its state.npz keeps them all)."""
    with np.load(folder / "state.npz") as state:
        return json.loads(str(state["timings"]))["loop"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", nargs="+", default=["park"], choices=WORLDS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--goals", type=int, default=4)
    parser.add_argument("--teach", type=float, default=60.0)
    parser.add_argument("--size", default="320x240")
    parser.add_argument("--config", default="offline")
    parser.add_argument("--json", type=Path, help="the table as JSON; written after each run as well, so that a run cut "
                        "short leaves what it measured")
    parser.add_argument("--keep", type=Path)
    parser.add_argument("--picture", type=Path)
    parser.add_argument("--reuse", action="store_true", help="read back the runs --keep already holds finished with "
                        "these settings instead of running them again")
    parser.add_argument("--planner-cost", nargs="*", metavar="PLANNER",
                        help="only time one plan of each planner (default astar, dwa) on the same maps (CPU ms)")
    parser.add_argument("--tabulate", type=Path, metavar="DIR", help="only print the table of the runs kept in DIR")
    args = parser.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    if args.planner_cost is not None:
        result = planner_cost(args.worlds[0], args.seeds[0], args.planner_cost or ("astar", "dwa"), size=(w, h),
                              teach=args.teach)
    elif args.tabulate:
        result = tabulate(args.tabulate)
    else:
        result = main(args.worlds, args.seeds, args.goals, args.teach, (w, h), args.config, args.keep, args.picture,
                      args.json, args.reuse)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1))
