"""The study's feature pre-pass: the features of every frame computed once, spread over the workers, before the cells.

Cells that differ only in what they learn (seeds, learning or supervision settings) see
the same features. Run side by side from an empty cache, each would compute them itself
(the first cells of a study all start at once); so before the cells each group of cells
that shares a backbone, subsampler, image size and recording gets `parts` pre-pass jobs,
job k taking every parts-th frame of each camera from the k-th on, and each frame goes
through the feature extractor exactly as a replay's does (so the entries are those the
replay would write: the models stay bit for bit those of an uncached study). The cells
then read every frame from the cache.

A job is a `Cell` whose cell.json holds a "prepass" entry; the backends run it like any
cell (`worker.run_cell` hands it to `run_prepass`). A job that fails, or finds the cache
cannot be written, costs the cells nothing but time: they compute what they miss.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .cells import Cell

PREPASS = "prepass"  # OUT/prepass/CONFIG/RECORDING/partK: each job's cell.json and log.txt


@dataclass
class PrepassJob(Cell):
    part: int = 0
    parts: int = 1

    @property
    def name(self) -> str:
        return f"pre-pass {self.config}/{self.recording} part {self.part + 1}/{self.parts}"

    def folder(self, out: Path) -> Path:
        return out / PREPASS / self.config / self.recording / f"part{self.part}"


def prepass_jobs(cells: list[Cell], parts: int) -> list[PrepassJob]:
    """`parts` jobs for each group of at least two cells whose features are alike (the backbone, subsampler,
    image size, resizing and device of their configs, and their recording); none for a cell alone."""
    groups: dict[str, list[Cell]] = {}
    for cell in cells:
        config = cell.identity["config"]
        key = json.dumps([config[k] for k in ("backbone", "subsampler", "image_size", "image_resize")] +
                         [config["runtime"]["device"], config["runtime"]["threads"], cell.identity["recording"]],
                         sort_keys=True)
        groups.setdefault(key, []).append(cell)
    return [PrepassJob(first.config, first.recording, first.seed,
                       {"prepass": {"config": first.identity["config"], "recording": first.identity["recording"],
                                    "part": part, "parts": parts}}, None, first.feature_cache, part, parts)
            for first, *others in groups.values() if others and first.feature_cache for part in range(parts)]


def run_prepass(folder: Path, job: dict, cache) -> int:
    """One job (`job`: its cell.json "prepass" entry) into `cache` (a `FeatureCache`); a line every 10 s of
    progress and one at the end say how far it is and what it did. Returns the exit status."""
    from tqdm import tqdm

    from ...config import validate
    from ...data.recording import Recording
    from ...pipeline.build import build_pipeline
    from ...plugin.registry import get_registry

    config = validate(job["config"], str(folder / "cell.json"), get_registry())
    recording = Recording(job["recording"], lenient=True)
    part, parts = job["part"], job["parts"]
    total = sum(len(range(part, recording.frame_count(name), parts)) for name in recording.cameras)
    begin = time.monotonic()
    pipeline = build_pipeline(config, parallel=True, cache=cache)  # as a replay builds it: the same entries
    if not pipeline.extractor.caches_backbone:
        pipeline.close()
        print(f"pre-pass part {part + 1}/{parts}: nothing to do, backbone '{config.backbone.name}' is not cached "
              "(Backbone.cacheable is False); each cell computes its own features")
        return 0
    done = 0
    try:
        with tqdm(total=total, unit="frame", desc=f"pre-pass part {part + 1}/{parts}", file=sys.stderr) as bar:
            for name in recording.cameras:
                for frame in recording.frames(name, on_error=lambda error: None, select=slice(part, None, parts)):
                    try:
                        pipeline.extractor(frame.image, frame.source)
                    except Exception as exc:  # noqa: BLE001  (the replay reports the frame; its cell computes it)
                        print(f"{frame.source}: {type(exc).__name__}: {exc}; left to the cells", file=sys.stderr)
                    done += 1
                    bar.update()
                    if cache.unwritable:
                        break
                if cache.unwritable:
                    break
    finally:
        pipeline.close()
    if cache.unwritable:
        print(f"pre-pass part {part + 1}/{parts} stopped after {done} of {total} frames: the feature cache cannot "
              f"be written ({cache.unwritable}); each cell computes the features it misses")
        return 0
    c = cache.counts
    print(f"pre-pass part {part + 1}/{parts}: {done} frames of {job['recording']} in "
          f"{time.monotonic() - begin:.1f} s: {c['stored']} entries stored, {c['hits']} already there"
          + (f", {c['damaged']} damaged ones recomputed" if c["damaged"] else ""))
    return 0
