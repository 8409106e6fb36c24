"""Where a paper-slic replay frame's time goes, and whether a batch makes the backbone cheaper per frame.

Per frame of a simulated recording (640 x 480 PNG): decoding it, `paper-slic`'s SLIC on the
resized image, and its ViT-S/16 backbone (`weights: none`) per image and in batches of
`batch`, on 1 and 2 torch threads: the milliseconds per image, the median of `repeats`.
What `runtime.backbone_batch` can win on this machine: the batch's saving per image, and
the part of the frame that can run beside the backbone (docs/features.md).

    .venv/bin/python benchmarks/backbone_batch.py [--batch 8] [--repeats 5]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch


def _ms(fn, repeats: int, per: int = 1) -> float:
    fn()  # warm-up: first-call allocations and kernels
    times = []
    for _ in range(repeats):
        begin = time.perf_counter()
        fn()
        times.append((time.perf_counter() - begin) * 1000 / per)
    return statistics.median(times)


def main(batch: int = 8, repeats: int = 5) -> list[dict]:
    from wvn_plugins.config import load_config
    from wvn_plugins.data.recording import Recording
    from wvn_plugins.data.sim import simulate
    from wvn_plugins.pipeline.build import build_pipeline

    root = Path(tempfile.mkdtemp(prefix="wvn-bench-batch-"))
    try:
        simulate(root / "rec", duration=2.0, heldout=0, progress=False)
        recording = Recording(root / "rec")
        camera = next(iter(recording.cameras))
        frames = list(recording.frames(camera))[:batch]
        config = load_config("paper-slic", ["backbone.params.weights=none"])
        pipeline = build_pipeline(config, parallel=False)
        extractor, backbone = pipeline.extractor, pipeline.backbone
        images = [extractor.resized(f.image)[0] for f in frames]
        rows = [{"part": "decode (PNG, RGB)", "threads": 1, "batch": 1,
                 "ms_per_image": _ms(lambda: next(recording.frames(camera, select=slice(0, 1))), repeats)},
                {"part": "SLIC", "threads": 1, "batch": 1,
                 "ms_per_image": _ms(lambda: pipeline.subsampler.segment(images[0], None), repeats)}]
        for threads in (1, 2):
            torch.set_num_threads(threads)
            one = _ms(lambda: backbone.extract(images[0]), repeats)
            many = _ms(lambda: backbone.extract_batch(images), repeats, len(images))
            rows.append({"part": "backbone ViT-S/16", "threads": threads, "batch": 1, "ms_per_image": one})
            rows.append({"part": "backbone ViT-S/16", "threads": threads, "batch": len(images), "ms_per_image": many,
                         "vs_batch_1": one / many})
        pipeline.close()
        for row in rows:
            print(json.dumps(row), file=sys.stderr, flush=True)
        return rows
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    for row in main(args.batch, args.repeats):
        print(json.dumps(row))
