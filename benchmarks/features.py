"""Milliseconds per stage of feature extraction and inference, per plugin and per preset.

    .venv/bin/python benchmarks/features.py [--frames 20] [--threads N]
    from benchmarks.features import main; rows = main()

Frames are the four 299 x 224 WVN camera images (leggedrobotics/wild_visual_navigation,
assets/, MIT License, (c) 2022-2024 ETH Zurich, Matias Mattamala, Jonas Frey), resized
to 224 x 224; predictions are made at 299 x 224. All models have random weights (same
cost as trained ones). Medians over `frames` frames after 3 warm-up frames.

Per preset of presets.yaml: each stage, the whole frame (extraction + inference), and
what lies outside the backbone: frame - backbone, as a share of the backbone's time
(target <= 15 %) and of the frame; pixel inference alone as a share of the backbone
(target <= 10 %). A subsampler that needs no features runs beside the backbone, so only
the part of it that outlasts the backbone counts as outside. Torch gets one core fewer
than the machine has by default, the setting in which the extractor runs it beside
(`wvn_plugins.pipeline.features`); ``--threads`` changes that.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from wvn_plugins.config import load_config
from wvn_plugins.pipeline.features import FeatureExtractor
from wvn_plugins.plugin.interfaces import Context
from wvn_plugins.core.model import TraversabilityModel
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.core.pooling import segment_means
from wvn_plugins.core.types import Segments

ASSETS = Path(__file__).resolve().parent.parent / "tests" / "data" / "wvn_assets"  # WVN release assets, MIT
IMAGES = ["bahnhofstrasse_raw.png", "mountain_bike_trail_raw.png", "mpi_indoor_raw.png", "mpi_outdoor_raw.png"]
PRESETS = ["offline", "paper-slic", "paper-stego", "dino-random"]
BACKBONES = {
    "dino S/8": ("dino", {"model": "vit_small_patch8_224.dino", "weights": "none"}),
    "dino S/16": ("dino", {"model": "vit_small_patch16_224.dino", "weights": "none"}),
    "stego S/8": ("stego", {"model": "vit_small_patch8_224.dino", "weights": "none"}),
    "multiscale": ("multiscale", {}),
}
WARMUP = 3


def frames() -> list[np.ndarray]:
    return [cv2.cvtColor(cv2.imread(str(ASSETS / name)), cv2.COLOR_BGR2RGB) for name in IMAGES]


def build(slot: str, name: str, params: dict):
    return get_registry().get(slot, name).build(params, Context(seed=0))


def timed(fn, count: int) -> tuple[float, object]:
    """Median ms of `count` calls of fn(i) after the warm-up, and the last result."""
    times = []
    for i in range(WARMUP + count):
        start = time.perf_counter()
        result = fn(i)
        times.append((time.perf_counter() - start) * 1000)
    return float(np.median(times[WARMUP:])), result


def run_preset(name: str, images: list[np.ndarray], count: int) -> dict:
    overrides = [] if load_config(name).backbone.name == "multiscale" else ["backbone.params.weights=none"]
    config = load_config(name, overrides)
    backbone = build("backbone", config.backbone.name, config.backbone.params)
    subsampler = build("subsampler", config.subsampler.name, config.subsampler.params)
    inference = build("inference", config.inference.name, config.inference.params)
    model = TraversabilityModel(backbone.dim, config.learning.hidden).eval()
    stages: dict[str, list[float]] = {}
    with FeatureExtractor(backbone, subsampler, tuple(config.image_size)) as extractor:
        for i in range(WARMUP + count):
            image = images[i % len(images)]
            start = time.perf_counter()
            extraction = extractor(image)
            begin = time.perf_counter()
            inference.predict(model, extraction.features, extraction.segments, image.shape[:2])
            end = time.perf_counter()
            if i >= WARMUP:
                timings = {**extraction.timings_ms, "inference": (end - begin) * 1000, "frame": (end - start) * 1000}
                for stage, ms in timings.items():
                    stages.setdefault(stage, []).append(ms)
    row = {"kind": "preset", "name": name, "pipeline": f"{config.backbone.name} + {config.subsampler.name} + "
           f"{config.inference.name}"}
    row.update({f"{stage}_ms": round(float(np.median(ms)), 2) for stage, ms in stages.items()})
    outside = float(np.median(np.subtract(stages["frame"], stages["backbone"])))
    row["outside_ms"] = round(outside, 2)
    row["outside_pct_of_backbone"] = round(100 * outside / row["backbone_ms"], 1)
    row["outside_pct_of_frame"] = round(100 * outside / row["frame_ms"], 1)
    if config.inference.name == "pixel":
        row["pixel_pct_of_backbone"] = round(100 * row["inference_ms"] / row["backbone_ms"], 1)
    return row


def run_parts(images: list[np.ndarray], count: int) -> list[dict]:
    resized = [cv2.resize(image, (224, 224), interpolation=cv2.INTER_AREA) for image in images]
    rows, features = [], {}
    for label, (name, params) in BACKBONES.items():
        backbone = build("backbone", name, params)
        ms, _ = timed(lambda i: backbone.extract(resized[i % len(resized)]), count)
        features[label] = [backbone.extract(image) for image in resized]
        rows.append({"kind": "backbone", "name": label, "median_ms": round(ms, 2), "dim": backbone.dim})
    subsamplers = {"slic": ("slic", {}, None), "slic downscale 1": ("slic", {"downscale": 1}, None),
                   "stego_knn on stego S/8 codes": ("stego_knn", {}, "stego S/8"),
                   "stego_knn on multiscale": ("stego_knn", {}, "multiscale"), "random": ("random", {}, None)}
    segments = {}
    for label, (name, params, source) in subsamplers.items():
        subsampler = build("subsampler", name, params)
        inputs = features[source] if source else [None] * len(resized)
        ms, _ = timed(lambda i: subsampler.segment(resized[i % len(resized)], inputs[i % len(resized)]), count)
        segments[label] = [subsampler.segment(image, f) for image, f in zip(resized, inputs)]
        rows.append({"kind": "subsampler", "name": label, "median_ms": round(ms, 2)})
    for source, seg in (("dino S/8", "slic"), ("dino S/16", "slic"), ("multiscale", "slic"), ("dino S/8", "random")):
        ms, _ = timed(lambda i: segment_means(features[source][i % 4].dense, segments[seg][i % 4]), count)
        rows.append({"kind": "pooling", "name": f"{seg} segments of {source}", "median_ms": round(ms, 2)})
    modes = [("segment", {}, "dino S/8", "slic"), ("segment", {}, "dino S/8", "random"),
             ("pixel", {}, "dino S/8", "slic"), ("pixel", {}, "stego S/8", "slic"),
             ("pixel", {}, "dino S/16", "slic"), ("pixel", {"method": "naive"}, "dino S/8", "slic")]
    for name, params, source, seg in modes:
        mode = build("inference", name, params)
        model = TraversabilityModel(features[source][0].dim).eval()
        pooled = [Segments(s, segment_means(f.dense, s)) for f, s in zip(features[source], segments[seg])]
        size = images[0].shape[:2]
        ms, _ = timed(lambda i: mode.predict(model, features[source][i % 4], pooled[i % 4], size), count)
        label = f"{name}{' naive' if params else ''} on {source}, {seg} segments"
        rows.append({"kind": "inference", "name": label, "median_ms": round(ms, 2)})
    return rows


def main(frames_per_run: int = 20, threads: int | None = None) -> list[dict]:
    """`threads`: torch threads; default one core fewer than the machine has (see below)."""
    default_threads = torch.get_num_threads()
    torch.set_num_threads(threads or max(1, (os.cpu_count() or 1) - 1))
    try:
        images = frames()
        rows = run_parts(images, frames_per_run) + [run_preset(name, images, frames_per_run) for name in PRESETS]
        for row in rows:
            row.update(threads=torch.get_num_threads(), frames=frames_per_run, load_avg=round(os.getloadavg()[0], 2))
    finally:
        torch.set_num_threads(default_threads)
    return rows


def print_table(rows: list[dict]) -> None:
    print(f"torch threads: {rows[0]['threads']}, frames per median: {rows[0]['frames']}, "
          f"load average at the end: {rows[-1]['load_avg']}\n")
    print(f"{'stage':<11} {'plugin':<42} {'median ms':>9}")
    for row in rows:
        if row["kind"] != "preset":
            print(f"{row['kind']:<11} {row['name']:<42} {row['median_ms']:>9.2f}")
    stages = ["resize", "backbone", "subsampler", "pooling", "inference", "frame", "outside"]
    print(f"\n{'preset':<12} {'pipeline':<28} " + " ".join(f"{s:>10}" for s in stages)
          + f" {'out/bb %':>8} {'out/frame %':>11} {'pixel/bb %':>10}")
    for row in rows:
        if row["kind"] == "preset":
            print(f"{row['name']:<12} {row['pipeline']:<28} " + " ".join(f"{row[s + '_ms']:>10.2f}" for s in stages)
                  + f" {row['outside_pct_of_backbone']:>8.1f} {row['outside_pct_of_frame']:>11.1f}"
                  + f" {row.get('pixel_pct_of_backbone', float('nan')):>10.1f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=20, help="frames per median (default 20)")
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: cores - 1)")
    args = parser.parse_args()
    print_table(main(args.frames, args.threads))
