"""End-to-end throughput: the replay runtime against the backbone alone, per preset.

For each preset that runs here (DINO/STEGO with random weights, which cost what real
ones do), on the same frames of one simulated recording: frames/s of the backbone
alone (resized frames in a loop, warm; measured before and after the replay, since
this machine's speed drifts), frames/s of the whole replay (`wvn run`: features,
segments, mission graph, supervision, training at 10 Hz of recording time, inference
on every frame), their ratio (target >= 0.85), the same ratio from inside the replay
(its mean backbone ms over its wall ms per frame: immune to the drift, blind to what
the replay does to the backbone's speed), the ms per frame spent outside the backbone,
and ms per training step.

    .venv/bin/python benchmarks/end_to_end.py [--presets offline paper-slic] [--seconds 8] [--devices cpu cuda]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch

import wvn_plugins  # noqa: F401  (thread policy before torch loads)
from wvn_plugins.config import load_config
from wvn_plugins.core.images import resize
from wvn_plugins.pipeline.build import build_pipeline
from wvn_plugins.data.recording import Recording
from wvn_plugins.runtime.replay import run_replay
from wvn_plugins.data.sim import simulate

PRESETS = {
    "offline": [],
    "paper-slic": ["backbone.params.weights=none"],
    "dino-random": ["backbone.params.weights=none"],
    "paper-stego": ["backbone.params.weights=none"],
}
COMMON = ["runtime.overlays=0", "runtime.checkpoint_period=100000"]
WARMUP = 3


def backbone_fps(config, frames) -> float:
    pipeline = build_pipeline(config)
    images = [resize(f.image, tuple(config.image_size)) for f in frames]
    with torch.inference_mode():
        for image in images[:WARMUP]:
            pipeline.backbone.extract(image)
        start = time.perf_counter()
        for image in images:
            pipeline.backbone.extract(image)
        elapsed = time.perf_counter() - start
    pipeline.close()
    return len(images) / elapsed


def run(preset: str, recording: Path, device: str = "cpu") -> dict:
    config = load_config(preset, PRESETS[preset] + COMMON + [f"runtime.device={device}"])
    frames = list(Recording(recording).frames("front"))
    before = backbone_fps(config, frames)
    with tempfile.TemporaryDirectory() as out:
        metrics = run_replay(config, recording, out, progress=False)
    after = backbone_fps(config, frames)  # before and after: the machine's speed drifts by minutes
    alone = 2 / (1 / before + 1 / after)  # frames/s of the mean ms per frame
    replay = metrics["throughput"]["frames_per_s"]
    timings = metrics["timings_ms"]
    backbone_ms = timings["backbone"]["mean"]
    return {
        "preset": preset,
        "device": torch.cuda.get_device_name() if device.startswith("cuda") else "cpu",
        "threads": torch.get_num_threads(),
        "frames": metrics["frames"]["processed"],
        "backbone_fps": alone,
        "replay_fps": replay,
        "ratio": replay / alone,
        # the same ratio from inside the run: the replay's own backbone time over its wall time per frame
        "ratio_in_run": backbone_ms * replay / 1000,
        "outside_backbone_ms": 1000 / replay - backbone_ms,
        "training_step_ms": timings.get("training_step", {}).get("median", float("nan")),
        "training_steps": metrics["training"]["steps"],
    }


def main(presets=tuple(PRESETS), seconds: float = 8.0, fps: float = 10.0, devices=None) -> list[dict]:
    """`devices`: default the CPU, plus CUDA where available (rows name the GPU)."""
    devices = devices or (["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
    with tempfile.TemporaryDirectory() as tmp:
        recording = simulate(Path(tmp) / "rec", seed=0, duration=seconds, fps=fps, heldout=0)
        return [run(preset, recording, device) for device in devices for preset in presets]


def table(rows: list[dict]) -> str:
    lines = ["| preset | device | backbone frames/s | replay frames/s | ratio (>= 0.85) | ratio in the run | "
             "ms per frame outside the backbone | training step ms |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['device']} | {r['backbone_fps']:.2f} | {r['replay_fps']:.2f} | "
                     f"{r['ratio']:.2f} {'met' if r['ratio'] >= 0.85 else 'not met'} | {r['ratio_in_run']:.2f} | "
                     f"{r['outside_backbone_ms']:.1f} | {r['training_step_ms']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", nargs="+", default=list(PRESETS), choices=list(PRESETS))
    parser.add_argument("--seconds", type=float, default=8.0, help="simulated recording length")
    parser.add_argument("--fps", type=float, default=10.0, help="camera frames per second of the recording")
    parser.add_argument("--devices", nargs="+", help="default: cpu, and cuda where available")
    args = parser.parse_args()
    rows = main(args.presets, args.seconds, args.fps, args.devices)
    print(table(rows))
    print(f"median ratio {statistics.median(r['ratio'] for r in rows):.2f}")
