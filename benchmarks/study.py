"""Wall time of one study with and without the feature cache and per backend, and the replay with the backbone batched.

The study is `wvn study` (a fresh process, imports included) of `paper-slic` with
`backbone.params.weights=none` (no weights on the machine), `seeds` seeds on one
simulated recording of `duration` s, `--workers 2 --threads 1`:

- no cache (`--no-feature-cache`);
- the study's cache, empty at the start (the feature pre-pass fills it, then the cells read
  it), run once before and once after the uncached study and the two averaged (`runs_s`):
  this machine's speed drifts by up to 2x over minutes;
- the cache filled by the run before (a study that adds seeds to one done before);
- the Ray backend (a local Ray instance, 1 CPU per cell) with an empty cache, against the
  process backend's run with an empty cache just before it.

Every cell's model.pt of each cached run is compared bit for bit with the uncached one.
The replay rows: frames/s of one `wvn run` of the recording with `runtime.backbone_batch`
1 and `batch` (the replay's own throughput, metrics.json).

    .venv/bin/python benchmarks/study.py [--duration 30] [--seeds 5] [--no-ray] [--parts study replay]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch
import yaml

WVN = str(Path(sys.executable).with_name("wvn"))
SET = ["backbone.params.weights=none", "runtime.overlays=0"]


def _study(root: Path, out: Path, *extra: str) -> float:
    begin = time.monotonic()
    result = subprocess.run([WVN, "study", str(root / "study.yaml"), "--out", str(out), "--workers", "2",
                             "--threads", "1", *extra], capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"wvn study {' '.join(extra)} failed:\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}")
    return time.monotonic() - begin


def _models(out: Path) -> dict[str, dict]:
    return {str(path.parent.relative_to(out)): torch.load(path, weights_only=True)["model"]["state_dict"]
            for path in sorted((out / "cells").glob("*/*/*/model.pt"))}


def _identical(a: dict[str, dict], b: dict[str, dict]) -> bool:
    return a.keys() == b.keys() and all(
        a[c].keys() == b[c].keys() and all(torch.equal(a[c][k], b[c][k]) for k in a[c]) for c in a)


def _replay_fps(recording: Path, out: Path, batch: int) -> float:
    result = subprocess.run([WVN, "run", "paper-slic", "--recording", str(recording), "--out", str(out), "--quiet",
                             *[f"--set={s}" for s in [*SET, f"runtime.backbone_batch={batch}"]]],
                            capture_output=True, text=True)
    if result.returncode not in (0, 1) or not (out / "metrics.json").is_file():  # 1: no training step (a short drive)
        raise RuntimeError(f"wvn run (batch {batch}) failed:\n{result.stderr[-2000:]}")
    return float(json.loads((out / "metrics.json").read_text())["throughput"]["frames_per_s"])


def main(duration: float = 30.0, seeds: int = 5, batch: int = 8, ray: bool = True,
         parts: tuple[str, ...] = ("study", "replay")) -> list[dict]:
    from wvn_plugins.data.sim import simulate

    root = Path(tempfile.mkdtemp(prefix="wvn-bench-study-"))
    try:
        simulate(root / "rec", duration=duration, heldout=0, progress=False)
        study = {"configs": {"slic": "paper-slic"}, "seeds": list(range(seeds)), "recordings": {"rec": str(root / "rec")},
                 "set": SET}
        (root / "study.yaml").write_text(yaml.safe_dump(study))
        base = {"preset": "paper-slic", "recording_s": duration, "cells": seeds, "backbone_batch": 1}
        rows = []
        if "study" in parts:
            # This machine's speed drifts by up to 2x over minutes: the cached study runs before and after
            # the uncached one and the two are averaged; Ray runs right after the second, its reference.
            cold = _study(root, root / "cold")
            warm = _study(root, root / "warm", "--feature-cache", str(root / "cold" / "feature-cache"))
            uncached = _study(root, root / "none", "--no-feature-cache")
            cold_after = _study(root, root / "cold-after")
            on_ray = _study(root, root / "ray", "--backend", "ray") if ray else None
            reference = _models(root / "none")
            cold_mean = (cold + cold_after) / 2
            rows.append({**base, "part": "study", "backend": "process", "cache": "none", "wall_s": uncached,
                         "speedup": 1.0, "models_identical": True})
            rows.append({**base, "part": "study", "backend": "process", "cache": "empty at the start",
                         "wall_s": cold_mean, "speedup": uncached / cold_mean, "runs_s": f"{cold:.1f}, {cold_after:.1f}",
                         "models_identical": all(_identical(reference, _models(root / name)) for name in ("cold", "cold-after"))})
            rows.append({**base, "part": "study", "backend": "process", "cache": "filled by the run before",
                         "wall_s": warm, "speedup": uncached / warm,
                         "models_identical": _identical(reference, _models(root / "warm"))})
            if on_ray is not None:
                rows.append({**base, "part": "study", "backend": "ray (local)", "cache": "empty at the start",
                             "wall_s": on_ray, "speedup": uncached / on_ray, "vs_process": on_ray / cold_after,
                             "models_identical": _identical(reference, _models(root / "ray"))})
        if "replay" in parts:
            one = _replay_fps(root / "rec", root / "run1", 1)
            many = _replay_fps(root / "rec", root / f"run{batch}", batch)
            same = _identical({"": _model(root / "run1")}, {"": _model(root / f"run{batch}")})
            rows.append({**base, "cells": 1, "part": "replay", "backend": "-", "cache": "none",
                         "frames_per_s": one, "speedup": 1.0, "models_identical": True})
            rows.append({**base, "cells": 1, "part": "replay", "backend": "-", "cache": "none", "backbone_batch": batch,
                         "frames_per_s": many, "speedup": many / one, "models_identical": same})
        for row in rows:
            print(json.dumps(row), file=sys.stderr, flush=True)  # kept in the log, whatever the caller does
        return rows
    finally:
        shutil.rmtree(root, ignore_errors=True)


def _model(run: Path) -> dict:
    return torch.load(run / "model.pt", weights_only=True)["model"]["state_dict"]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0)
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--no-ray", action="store_true")
    parser.add_argument("--parts", nargs="+", choices=("study", "replay"), default=("study", "replay"))
    args = parser.parse_args()
    for row in main(args.duration, args.seeds, args.batch, not args.no_ray, tuple(args.parts)):
        print(json.dumps(row))
