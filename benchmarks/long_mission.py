"""A 30-minute mission replayed, then run live: is memory bounded and the time per frame flat?

    .venv/bin/python benchmarks/long_mission.py                 # 30 min of recording at 5 fps, both runtimes
    .venv/bin/python benchmarks/long_mission.py --minutes 3     # a shorter run
    .venv/bin/python benchmarks/long_mission.py --runtime live  # only the live runtime (30 min of wall clock)
    from benchmarks.long_mission import main; rows = main(minutes=3)

Simulates a demonstration with `wvn sim` (`wvn_plugins.data.sim.simulate`, in its own process; duration = minutes x 60 s;
rendering costs ~20 ms a frame, so the default is 5 fps instead of the simulator's 10:
9000 frames for 30 minutes), then replays it with the `offline` preset and the release
values (images freed after `mission.image_max_age` = 30 s, checkpoints every
`runtime.checkpoint_period` = 60 s of wall-clock time). An observer hook
(`on_frame_processed`) records, per frame, the wall-clock time since the previous frame
(everything the replay did in between: extraction, inference, training steps, weight
hand-over, checkpoints) and the process's resident memory (psutil RSS). One row per
minute of recording time: frames, mean and median wall ms per frame, RSS at the end of
the minute, mission nodes, nodes still holding their image, and the bytes the mission
graph holds (`MissionNode.nbytes`). The recording is kept in --recording (reused when it
exists) so a second run skips the simulation.

The live runtime (`LiveRun` on `RecordingPlayback` at speed 1: the mission's own minutes of
wall clock) gets the same observer in its feature process; per minute of recording time its
rows give the frames processed, the RSS of the feature process and of the learning process
and their sum, and the mission nodes (from the learner's mission curve in metrics.json).
Memory is bounded when the sum grows by no more than the mission graph the replay measured
on the same recording (the learner keeps the same nodes, without images) plus 100 MiB.
"""

from __future__ import annotations

import argparse
import gc
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

from wvn_plugins import hookimpl
from wvn_plugins.config import load_config
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.data.recording import Recording
from wvn_plugins.runtime.live import LiveRun
from wvn_plugins.runtime.replay import Replay
from wvn_plugins.data.sources import RecordingPlayback
from wvn_plugins.data.sim import parse_size

MIB = 2**20


class Probe:
    """Observer plugin: per processed frame, its recording time, the wall clock, the RSS and its backbone ms."""

    def __init__(self):
        self.replay: Replay | None = None
        self.process = psutil.Process()
        # t, wall, rss, nodes, nodes with image, backbone ms
        self.samples: list[tuple[float, float, int, int, int, float]] = []

    @hookimpl
    def on_frame_processed(self, event):
        mission = self.replay.learner.mission
        self.samples.append((event.frame.t, time.perf_counter(), self.process.memory_info().rss, len(mission),
                             sum(node.image is not None for node in mission.nodes[-400:]),
                             event.timings_ms.get("backbone", float("nan"))))

    def mission_bytes(self) -> int:
        return sum(node.nbytes for node in self.replay.learner.mission.nodes)


def per_minute(samples, t0: float, minutes: int) -> list[dict]:
    rows = []
    for minute in range(minutes):
        inside = [i for i, s in enumerate(samples) if t0 + 60 * minute <= s[0] < t0 + 60 * (minute + 1)]
        if not inside:
            continue
        walls = [(samples[i][1] - samples[i - 1][1]) * 1000 for i in inside if i > 0]
        last = samples[inside[-1]]
        rows.append({
            "minute": minute + 1, "frames": len(inside),
            "ms_per_frame": statistics.fmean(walls) if walls else float("nan"),
            "median_ms": statistics.median(walls) if walls else float("nan"),
            "p99_ms": sorted(walls)[int(0.99 * (len(walls) - 1))] if walls else float("nan"),
            # the backbone's cost does not depend on the mission: where it rises too, the machine slowed
            "backbone_median_ms": statistics.median(samples[i][5] for i in inside),
            "rss_mib": last[2] / MIB, "nodes": last[3], "images_kept": last[4],
        })
    return rows


def main(minutes: int = 30, fps: float = 5.0, size: str = "320x240", preset: str = "offline", overrides=(),
         recording: str | None = None, out: str | None = None, json_path: str | None = None,
         runtime: str = "both") -> list[dict]:
    """Per-minute rows, then one summary row (minute "all") with the verdicts, per runtime ("replay", "live" or
    "both"); `preset`: name or YAML file."""
    scratch = tempfile.TemporaryDirectory(prefix="long_mission_")
    recording = Path(recording or Path(scratch.name) / f"sim_{minutes}min_{fps:g}fps")
    if not (recording / "recording.yaml").is_file():
        started = time.monotonic()
        print(f"simulating {minutes} min at {fps:g} fps into {recording} ...", file=sys.stderr)
        parse_size(size)  # in its own process: the simulator's world must not count in this one's RSS
        subprocess.run([sys.executable, "-m", "wvn_plugins.cli", "sim", str(recording), "--duration",
                        str(60.0 * minutes), "--fps", str(fps), "--size", size, "--heldout", "0"],
                       check=True, stdout=subprocess.DEVNULL)
        print(f"  {time.monotonic() - started:.0f} s", file=sys.stderr)
    rec = Recording(recording)
    t0 = rec.time_span()[0]

    config = load_config(preset, ["runtime.overlays=0", *overrides])
    rows: list[dict] = []
    mission_mib = None
    if runtime in ("replay", "both"):
        rows, mission_mib = run_replay(config, rec, recording, t0, minutes, fps, size, preset, scratch.name, out,
                                       json_path)
    if runtime in ("live", "both"):
        rows += run_live(config, recording, t0, minutes, scratch.name, mission_mib)
    scratch.cleanup()
    return rows


def run_replay(config, rec, recording, t0, minutes, fps, size, preset, scratch, out, json_path):
    probe = Probe()
    registry = get_registry()
    registry.add(probe, "long-mission-benchmark", name="long-mission-probe")
    try:
        gc.collect()
        out = Path(out or Path(scratch) / "out")
        replay = Replay(config, recording, out, progress=False)
        probe.replay = replay
        rss_start = probe.process.memory_info().rss / MIB
        started = time.monotonic()
        metrics = replay.run()
        wall = time.monotonic() - started
        mission_mib = probe.mission_bytes() / MIB
    finally:
        registry.manager.unregister(probe)
    rows = per_minute(probe.samples, t0, minutes)

    print(f"recording: {recording} ({rec.frame_count('front')} frames, {minutes} min at {fps:g} fps, "
          f"{size}); config {preset}, image_max_age {config.mission.image_max_age} s, "
          f"checkpoint_period {config.runtime.checkpoint_period} s")
    print(f"replay: {wall:.0f} s wall, {metrics['frames']['processed']} frames processed, "
          f"{metrics['training']['steps']} training steps, RSS before the run {rss_start:.0f} MiB, "
          f"mission graph at the end {mission_mib:.1f} MiB in {metrics['mission']['nodes']} nodes")
    print(f"{'minute':>6} {'frames':>6} {'ms/frame':>9} {'median':>7} {'p99':>7} {'backbone':>8} {'RSS MiB':>8} "
          f"{'nodes':>6} {'images':>6}")
    for r in rows:
        print(f"{r['minute']:>6} {r['frames']:>6} {r['ms_per_frame']:>9.1f} {r['median_ms']:>7.1f} "
              f"{r['p99_ms']:>7.1f} {r['backbone_median_ms']:>8.2f} {r['rss_mib']:>8.0f} {r['nodes']:>6} "
              f"{r['images_kept']:>6}")
    marks = {m: next((r for r in rows if r["minute"] == m), None) for m in (1, 10, 30)}
    print("RSS at " + ", ".join(f"{m} min: {r['rss_mib']:.0f} MiB" for m, r in marks.items() if r))
    if len(rows) >= 2:
        first, last = rows[0], rows[-1]
        print(f"ms per frame: first minute {first['ms_per_frame']:.1f} (median {first['median_ms']:.1f}), "
              f"last minute {last['ms_per_frame']:.1f} (median {last['median_ms']:.1f})")
    if json_path:
        Path(json_path).write_text(json.dumps({"rows": rows, "wall_s": wall, "rss_start_mib": rss_start,
                                               "mission_mib": mission_mib, "skipped": metrics["skipped"],
                                               "timings_ms": metrics["timings_ms"]}, indent=1))
    rows = [{"runtime": "replay", **row} for row in rows]
    return rows + [{"runtime": "replay", **verdict(rows, mission_mib)}], mission_mib


class LiveProbe:
    """Observer plugin in the live feature process: per processed frame, its recording time and both RSS."""

    def __init__(self):
        self.live: LiveRun | None = None
        self.process, self.learner = psutil.Process(), None
        self.samples: list[tuple[float, int, int]] = []  # t, feature RSS, learner RSS

    @hookimpl
    def on_frame_processed(self, event):
        if self.learner is None:
            self.learner = psutil.Process(self.live.learner_pid)
        self.samples.append((event.frame.t, self.process.memory_info().rss, self.learner.memory_info().rss))


def run_live(config, recording: Path, t0: float, minutes: int, scratch: str, mission_mib: float | None) -> list[dict]:
    """`LiveRun` on the recording played at speed 1, with `LiveProbe`: rows per minute and the verdict row."""
    probe = LiveProbe()
    registry = get_registry()
    registry.add(probe, "long-mission-benchmark", name="long-mission-live-probe")
    try:
        gc.collect()
        live = LiveRun(config, RecordingPlayback(recording, 1.0), Path(scratch) / "live", progress_period=60.0)
        probe.live = live
        print(f"live: {minutes} min of wall clock ...", file=sys.stderr)
        metrics = live.run()
    finally:
        registry.manager.unregister(probe)
    curve = metrics["mission"]["curve"]
    rows = []
    for minute in range(minutes):
        inside = [s for s in probe.samples if t0 + 60 * minute <= s[0] < t0 + 60 * (minute + 1)]
        if not inside:
            continue
        t, feature, learner = inside[-1]
        nodes = [n for ct, n in zip(curve["t"], curve["nodes"]) if ct <= t]
        rows.append({"runtime": "live", "minute": minute + 1, "frames": len(inside), "rss_mib": (feature + learner) / MIB,
                     "feature_rss_mib": feature / MIB, "learner_rss_mib": learner / MIB,
                     "nodes": nodes[-1] if nodes else 0})
    print(f"live: {metrics['frames']['processed']} frames processed, {metrics['training']['steps']} training steps, "
          f"{metrics['mission']['nodes']} mission nodes")
    print(f"{'minute':>6} {'frames':>6} {'feature':>8} {'learner':>8} {'RSS MiB':>8} {'nodes':>6}")
    for r in rows:
        print(f"{r['minute']:>6} {r['frames']:>6} {r['feature_rss_mib']:>8.0f} {r['learner_rss_mib']:>8.0f} "
              f"{r['rss_mib']:>8.0f} {r['nodes']:>6}")
    if len(rows) < 2 or mission_mib is None:
        return rows
    first, last = rows[0], rows[-1]
    growth = last["rss_mib"] - first["rss_mib"]
    note = (f"feature + learning process RSS {first['rss_mib']:.0f} -> {last['rss_mib']:.0f} MiB (minute "
            f"{first['minute']} -> {last['minute']}; feature {first['feature_rss_mib']:.0f} -> "
            f"{last['feature_rss_mib']:.0f}, learner {first['learner_rss_mib']:.0f} -> {last['learner_rss_mib']:.0f}), "
            f"the replay's mission graph {mission_mib:.0f} MiB")
    print(f"live: {note}")
    return rows + [{"runtime": "live", "minute": "all", "rss_flat": growth <= mission_mib + 100, "rss_note": note}]


def verdict(rows: list[dict], mission_mib: float) -> dict:
    """Memory is bounded when its growth is the mission graph's own bytes (no leak, images released);
    time is flat when the last minute's median ms per frame is within 25 % of the first's."""
    first, last = rows[0], rows[-1]
    growth = last["rss_mib"] - first["rss_mib"]
    slower = last["median_ms"] / first["median_ms"]
    return {
        "minute": "all",
        "rss_flat": growth <= 1.2 * mission_mib + 100,
        "rss_note": f"RSS {first['rss_mib']:.0f} -> {last['rss_mib']:.0f} MiB (minute {first['minute']} -> "
                    f"{last['minute']}), mission graph {mission_mib:.0f} MiB",
        "time_flat": slower <= 1.25,
        "time_note": f"median {first['median_ms']:.1f} -> {last['median_ms']:.1f} ms/frame ({slower:.2f}x; "
                     f"the backbone alone {first['backbone_median_ms']:.2f} -> {last['backbone_median_ms']:.2f} ms, "
                     f"{last['backbone_median_ms'] / first['backbone_median_ms']:.2f}x)",
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=int, default=30, help="minutes of recording (default 30)")
    parser.add_argument("--fps", type=float, default=5.0, help="camera frames per second (default 5)")
    parser.add_argument("--size", default="320x240", help="image WIDTHxHEIGHT")
    parser.add_argument("--config", default="offline", help="preset or YAML file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--recording", help="where the simulated recording is kept (reused when it exists)")
    parser.add_argument("--out", help="output folder of the run (default: a temporary folder)")
    parser.add_argument("--json", help="also write the replay's rows and summary to this file")
    parser.add_argument("--runtime", choices=("replay", "live", "both"), default="both",
                        help="which runtime to measure (default both; live takes the mission's minutes of wall clock)")
    cli = parser.parse_args()
    main(cli.minutes, cli.fps, cli.size, cli.config, cli.overrides, cli.recording, cli.out,
         cli.json, cli.runtime)
