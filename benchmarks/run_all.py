"""`make bench`: every benchmark, repeated in fresh processes, written to BENCHMARKS.md.

Each benchmark module exposes ``main(**kwargs) -> list[dict]``. A run is one fresh
Python process (no warm caches shared between runs); rows of repeated runs are matched
by their non-float fields, and every float is reported as the median with the spread
(min-max) over the repeats. Timings on a shared 2-core machine are noisy: compare
ratios measured in the same run (the end-to-end ratio, the per-node flatness), not
absolute numbers across days.

    .venv/bin/python benchmarks/run_all.py [--quick] [--only features training] [--kwargs '{"seeds": [0]}']

With --only, the other benchmarks' sections and target rows of the existing file are kept and
the header names what was rerun, at which commit. --kwargs (JSON) overrides the keyword
arguments of the benchmarks run; the header's command line records it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Bench:
    name: str
    repeats: int
    kwargs: dict = field(default_factory=dict)
    quick: dict = field(default_factory=dict)  # kwargs for --quick
    key: tuple[str, ...] | None = None  # the fields that tell its rows apart (default: all but floats, bools)


BENCHES = [
    Bench("features", 3, {"frames_per_run": 20}, {"frames_per_run": 8}),
    Bench("training", 3, {}, {"steps": 100}),
    Bench("supervision", 1, {}, {"sizes": (100, 1000)}),
    # counts (frames, steps) may differ between runs, e.g. a frame skipped: not a different row
    Bench("end_to_end", 3, {}, {"presets": ("offline", "paper-slic"), "seconds": 4.0}, key=("preset", "device")),
    Bench("long_mission", 1, {}, {"minutes": 3}),
    Bench("cli", 1, {"runs": 5}, {"runs": 2}),
    # make bench: the dev and test worlds at 60 and 240 s (the full 5 x 4 grid: benchmarks/quality.py alone)
    Bench("quality", 1, {"seeds": (0, 1), "durations": (60, 240), "workers": 2},
          {"worlds": ("park", "photo"), "seeds": (0,), "durations": (60,)}, key=("world", "seed", "duration")),
    # the study: a 30 s recording (300 frames a cell)
    Bench("study", 1, {"duration": 30.0}, {"duration": 8.0, "seeds": 2}, key=("part", "backend", "cache", "backbone_batch")),
    # the closed loop: 2 seeds x the 4 families, 3 goals, a 160 x 120 camera (5 seeds: benchmarks/navigation.py alone)
    Bench("navigation", 1, {"worlds": ("park", "meadow", "photo", "forest"), "seeds": (0, 1), "goals": 3, "teach": 45.0,
                            "size": (160, 120)},
          {"worlds": ("park",), "seeds": (0,), "goals": 1, "teach": 30.0, "size": (96, 72)}, key=("world", "baseline")),
]


def run_once(bench: Bench, kwargs: dict) -> list[dict]:
    # imported as benchmarks.NAME, not run from its path: a benchmark that hands its own functions to
    # worker processes (quality.py's --workers) needs a module they can import them from
    code = (
        f"import importlib, json, sys; sys.path.insert(0, {str(ROOT)!r}); "
        f"module = importlib.import_module('benchmarks.{bench.name}'); "
        f"rows = module.main(**json.loads(sys.argv[1])); "
        "print('\\n@@ROWS@@' + json.dumps(rows, default=str))"
    )
    result = subprocess.run([sys.executable, "-c", code, json.dumps(kwargs)], capture_output=True, text=True,
                            cwd=ROOT / "benchmarks")
    if result.returncode != 0:
        raise RuntimeError(f"benchmark {bench.name} failed:\n{result.stderr[-3000:]}")
    return json.loads(result.stdout.rsplit("@@ROWS@@", 1)[1])


def aggregate(runs: list[list[dict]], key: tuple[str, ...] | None = None) -> list[dict]:
    """Match rows across runs by `key` (default: their fields that are not floats or bools);
    floats, and numbers outside the key that differ, become (median, min, max); verdicts hold when all do."""
    matched: dict[tuple, list[dict]] = {}
    for rows in runs:
        for row in rows:
            # rows are told apart by their names and sizes, not by results (floats, verdicts)
            fields = key or [k for k, v in row.items() if not isinstance(v, (float, bool))]
            matched.setdefault(tuple((k, row[k]) for k in fields), []).append(row)

    def merge(values):
        if isinstance(values[0], bool):
            return all(values)
        if isinstance(values[0], float) or (isinstance(values[0], int) and len(set(values)) > 1):
            return _spread([float(v) for v in values])
        return values[0]

    return [{k: merge([r[k] for r in rows]) for k in rows[0]} for rows in matched.values()]


def _spread(values: list[float]) -> dict:
    return {"median": statistics.median(values), "min": min(values), "max": max(values), "n": len(values)}


def cell(value) -> str:
    if isinstance(value, dict) and "median" in value:
        m, lo, hi = value["median"], value["min"], value["max"]
        return f"{m:.3g}" if value["n"] == 1 or lo == hi else f"{m:.3g} ({lo:.3g}-{hi:.3g})"
    if isinstance(value, bool):
        return "yes" if value else "no"
    return str(value)


def markdown_table(rows: list[dict]) -> str:
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns]
    lines = ["| " + " | ".join(columns) + " |", "|" + " --- |" * len(columns)]
    lines += ["| " + " | ".join(cell(row.get(c, "")) for c in columns) + " |" for row in rows]
    return "\n".join(lines)


def median(value) -> float:
    return value["median"] if isinstance(value, dict) else float(value)


# --- targets (issues #3, #4, #6, #7, #8) -------------------------------------------------


def targets(results: dict[str, list[dict]]) -> list[tuple[str, bool, str]]:
    out = []
    for row in results.get("end_to_end", []):
        ratio = median(row["ratio"])
        out.append((f"replay >= 0.85 x backbone-only throughput, {row['preset']} ({row['device']})", ratio >= 0.85,
                    f"{ratio:.2f} ({median(row['replay_fps']):.1f} vs {median(row['backbone_fps']):.1f} frames/s; "
                    f"{median(row['ratio_in_run']):.2f} from the replay's own backbone time)"))
    for row in results.get("training", []):
        if row["part"] == "step" and row["segments"] >= 700 and row.get("budget", True):
            ms = median(row["median_ms"])
            out.append((f"training step (8 nodes, {row['segments']} segments, E={row['dim']}) <= 10 ms, "
                        f"{row['threads']} threads, {row['learning']}",
                        ms <= 10, f"{ms:.2f} ms"))
    sup = {row["nodes"]: median(row["update_ms_median"]) for row in results.get("supervision", [])}
    if len(sup) >= 2:
        small, large = sup[min(sup)], sup[max(sup)]
        out.append((f"footprint update flat from {min(sup)} to {max(sup)} mission nodes (ratio <= 1.5)",
                    large / small <= 1.5, f"{small:.2f} -> {large:.2f} ms ({large / small:.2f}x)"))
    for row in results.get("features", []):
        if row.get("kind") == "preset":
            pct = median(row["outside_pct_of_backbone"])
            out.append((f"outside the backbone <= 15% of backbone time, {row['name']}", pct <= 15, f"{pct:.1f}%"))
            if "pixel_pct_of_backbone" in row:
                pct = median(row["pixel_pct_of_backbone"])
                out.append((f"pixel inference <= 10% of backbone time, {row['name']}", pct <= 10, f"{pct:.1f}%"))
    for row in results.get("long_mission", []):
        for key, text in (("rss_flat", "resident memory bounded over the mission"),
                          ("time_flat", "per-frame time flat from first to last minute")):
            if key in row:
                where = ", live" if row.get("runtime") == "live" else ""
                out.append((text + where, bool(row[key]), row.get(key.replace("flat", "note"), "")))
    for row in results.get("quality", []):
        a, world = median(row["auroc"]), f"{row['world']} ({row['split']}) seed {row['seed']}"
        if row["duration"] == 60 and row["split"] == "test":
            out.append((f"AUROC on unseen views >= 0.90 after 60 s, {world}", a >= 0.9, f"{a:.3f}"))
            share = median(row["of_ceiling"])
            out.append((f"AUROC >= 90 % of the GT-trained ceiling after 60 s, {world}", share >= 0.9, f"{share:.2f}"))
        if row["drop"] is not None:
            drop = median(row["drop"])
            out.append((f"in-run AUROC drop <= 0.10, {world}, {row['duration']} s", drop <= 0.1, f"{drop:.3f}"))
    for row in results.get("study", []):
        what = f"{row['cells']}-seed {row['preset']} study of a {median(row['recording_s']):g} s recording"
        same = "models identical" if row["models_identical"] else "**models differ**"
        if row["part"] == "study" and row["backend"] == "process" and row["cache"] != "none":
            x = median(row["speedup"])
            out.append((f">= 3x faster with the feature cache ({row['cache']}), {what}", x >= 3 and row["models_identical"],
                        f"{x:.2f}x ({median(row['wall_s']):.0f} s; {same})"))
        if "vs_process" in row:
            r = median(row["vs_process"])
            out.append((f"Ray backend within 15 % of the process backend, {what}", r <= 1.15,
                        f"{r:.2f} x the process backend's wall time ({median(row['wall_s']):.0f} s; {same})"))
        if row["part"] == "replay" and row["backbone_batch"] > 1:
            x = median(row["speedup"])
            out.append((f"replay frames/s >= 1.2x with runtime.backbone_batch={row['backbone_batch']}, {row['preset']}",
                        x >= 1.2, f"{x:.2f}x ({median(row['frames_per_s']):.2f} frames/s; {same})"))
    nav: dict[str, dict[str, dict]] = {}
    for row in results.get("navigation", []):
        nav.setdefault(row["world"], {})[row["baseline"]] = row
    for world, rows in nav.items():
        learned, geometry = rows.get("learned"), rows.get("geometry")
        if learned is None:
            continue
        what = f"{world} (seeds {'/'.join(map(str, learned['seeds']))}, {learned['goals']} goals)"
        share = median(learned["success"])
        out.append((f"learned reaches >= 90 % of goals, {what}", share >= 0.9, f"{100 * share:.0f} %"))
        if geometry is not None:
            mine, theirs = median(learned["mud_s"]), median(geometry["mud_s"])
            less = 1 - mine / theirs if theirs > 0 else None
            out.append((f"learned >= 70 % less time in mud than geometry-only, {what}", less is not None and less >= 0.7,
                        f"{mine:.1f} vs {theirs:.1f} s" + (f" ({100 * less:.0f} % less)" if less is not None else
                                                           " (geometry spent none: nothing to compare)")))
            out.append((f"learned no more collisions than geometry-only, {what}",
                        median(learned["collisions"]) <= median(geometry["collisions"]),
                        f"{learned['collisions']} vs {geometry['collisions']}"))
        if learned["path_ratio"] is not None:
            ratio = median(learned["path_ratio"])
            out.append((f"learned path <= 1.2 x the oracle's, {what}", ratio <= 1.2, f"{ratio:.2f}"))
        loop, p95 = median(learned["loop_ms_mean"]), median(learned["loop_ms_p95"])
        out.append((f"mapping + planning + following <= 20 ms per frame, learned, {what}", loop <= 20,
                    f"{loop:.1f} ms mean, {p95:.1f} ms p95 (on the shared machine, not pinned to one core)"))
    return out


def machine() -> list[str]:
    import torch

    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor()) if Path("/proc/cpuinfo").exists() else platform.processor()
    memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "none"
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    return [
        f"- machine: {cpu}, {os.cpu_count()} cores, {memory:.0f} GiB; GPU: {gpu}",
        f"- Python {platform.python_version()}, torch {torch.__version__}, default torch threads "
        f"{torch.get_num_threads()}, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'PASSIVE (wvn default)')}",
        f"- commit {commit.strip() or '?'}, {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"- command: `make bench` (`{' '.join(['python', 'benchmarks/run_all.py', *sys.argv[1:]])}`)",
    ]


def kept_with(old: str, new: list[str], rerun: list[str]) -> list[str]:
    """The lines of `old` with the sections of `rerun` and their target rows taken from `new`, the rest kept.

    A target row names its benchmark (the table's second column): every old row of a rerun
    benchmark goes, whatever it was called, and the new ones take the place of the first of them.
    """
    def split(lines: list[str]) -> tuple[list[str], dict[str, list[str]]]:
        starts = [i for i, line in enumerate(lines) if line.startswith("## ")]
        return lines[:starts[0]], {lines[a][3:]: lines[a:b] for a, b in zip(starts, starts[1:] + [len(lines)])}

    def bench(line: str) -> str | None:
        cells = line.split(" | ")
        is_row = line.startswith("| ") and not line.startswith(("| target ", "| ---")) and len(cells) > 1
        return cells[1] if is_row else None

    head, sections = split(old.rstrip("\n").split("\n") + [""])
    new_head, fresh = split(new + [""])
    rows: dict[str, list[str]] = {}
    for line in fresh.pop("Targets"):
        if name := bench(line):
            rows.setdefault(name, []).append(line)
    targets = []
    for line in sections["Targets"]:
        name = bench(line)
        if name in rerun:
            targets += rows.pop(name, [])  # the first old row of a rerun benchmark: all its new ones here
        else:
            targets.append(line)
    end = max(i for i, line in enumerate(targets) if line.startswith("|")) + 1
    sections["Targets"] = targets[:end] + [line for lines in rows.values() for line in lines] + targets[end:]
    sections.update(fresh)
    mark = f"- rerun with --only {' '.join(rerun)}:"
    commit = next(line for line in new_head if line.startswith("- commit"))
    head = [line for line in head if not line.startswith(mark)]
    at = max(i for i, line in enumerate(head) if line.startswith("- ")) + 1
    machine_now = next(line for line in new_head if line.startswith("- machine:"))
    elsewhere = "" if machine_now in head else f", on another machine ({machine_now[2:]})"  # not the header's
    head = head[:at] + [f"{mark} {commit[2:]}{elsewhere}"] + head[at:]
    return (head + [line for section in sections.values() for line in section])[:-1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats and smaller sizes (a smoke run)")
    parser.add_argument("--only", nargs="+", choices=[b.name for b in BENCHES], help="run only these")
    parser.add_argument("--out", type=Path, default=ROOT / "BENCHMARKS.md")
    parser.add_argument("--kwargs", type=json.loads, default={}, metavar="JSON",
                        help="keyword arguments over those of the benchmarks run (with --only)")
    args = parser.parse_args()
    import wvn_plugins  # noqa: F401  (the thread policy every benchmark process inherits)

    results, durations = {}, {}
    for bench in BENCHES:
        if args.only and bench.name not in args.only:
            continue
        kwargs = {**bench.kwargs, **(bench.quick if args.quick else {}), **args.kwargs}
        repeats = 1 if args.quick else bench.repeats
        print(f"{bench.name}: {repeats} run(s) {kwargs or ''}", flush=True)
        start = time.monotonic()
        results[bench.name] = aggregate([run_once(bench, kwargs) for _ in range(repeats)], bench.key)
        durations[bench.name] = time.monotonic() - start
    text = ["# Benchmarks", "", "Written by `make bench` (benchmarks/run_all.py); do not edit by hand.", "",
            *machine(), "", "## Targets", "", "| target | benchmark | met | measured |", "| --- | --- | --- | --- |"]
    text += [f"| {name} | {bench} | {'met' if ok else '**not met**'} | {value} |"
             for bench, rows in results.items() for name, ok, value in targets({bench: rows})]
    for name, rows in results.items():
        repeats = 1 if args.quick else next(b.repeats for b in BENCHES if b.name == name)
        doc = (ROOT / "benchmarks" / f"{name}.py").read_text().split('"""')[1].strip().splitlines()[0]
        given = f" with --kwargs '{json.dumps(args.kwargs)}'" if args.kwargs else ""
        text += ["", f"## {name}", "", f"{doc} `benchmarks/{name}.py`{given}, {repeats} run(s), "
                 f"{durations[name]:.0f} s; floats are median (min-max) over runs.", "", markdown_table(rows)]
    if args.only and args.out.is_file():
        text = kept_with(args.out.read_text(), text, list(results))
    args.out.write_text("\n".join(text) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
