"""Learning quality on world families it was and was not tuned on, beside what the features allow.

    .venv/bin/python benchmarks/quality.py [--split dev|test|all | --worlds W ...] [--seeds 0 1 2 3 4]
        [--durations 60 120 240 600] [--fps 5] [--config offline] [--set KEY=VALUE ...]
        [--workers 2] [--json FILE] [--keep DIR] [--recordings DIR] [--real-overlays DIR] [--snapshots S ...]
    from benchmarks.quality import main; rows = main(worlds=["park"], seeds=[0], durations=[60])

The world families are split once, here, and the README keeps the split:

- DEV ("park", "meadow"): settings of the method were chosen while looking at these;
- TEST ("photo", "forest"): reported only, never used to choose a setting.

Per world, seed and duration, `wvn sim --world W --seed S --duration D --fps 5` writes a
demonstration (its route laid out for a drive of that length, crossing the low-traction
ground once) with 24 held-out views from poses the drive never had; the preset learns online
on the replay; the final model predicts the held-out views. Each row reports:

- auroc, accuracy (at the model's self-chosen threshold), threshold: over the held-out
  views' labelled pixels, as `wvn predict --labels` computes them;
- low_below, obstacle_below: the share of held-out pixels of the world's low-traction
  ground (mud, bog) and of its obstacles predicted below the threshold (untraversable);
- ceiling: the AUROC on the same views of a classifier fitted to the ground truth: a random
  forest on the mission nodes' segment embeddings (the very features and segments the
  learner had), each segment labelled by the majority of its labelled pixels; `of_ceiling`
  is auroc / ceiling, the share of what the features allow that the learner reached;
- walked_nn: a reference that knows only what the robot walked, as the learner does: the
  AUROC of minus the distance to the nearest segment that a footprint labelled traversed;
- drop: from the in-run evaluation (a frame against its label each second), the largest
  fall of the in-run AUROC (a rolling mean over 5 frames) below its running maximum after
  it first reached 0.8; None when it never did;
- drop_walked, walked_at: the same over the frames from 3 s after the robot first stood (1 s
  running) on the last kind of ground of its drive to be walked, and when it first stood on
  each. The largest falls come as it reaches ground it has not walked yet: mud that looks
  like the path, before it is felt, or tall grass that looks unlike anything walked, before
  it is stood on; nothing the robot has felt tells those apart, so a frame full of them
  falls whatever the learner does. What is left after is the learner's own swing;
- threshold_spread: p95 - p5 of the self-chosen threshold over the second half of the steps;
- within, decline (with --snapshots): the held-out AUROC of the same drive's model at those
  seconds (the replay stops there and resumes bit for bit), and how far it later fell below
  its value at the first snapshot: the same world and held-out views, a longer demonstration.
  (Rows of different durations are different worlds: each is laid out for its drive.)

Targets (issue 15): on every test world and seed, auroc >= 0.90 after 60 s and >= 90 % of
the ceiling; drop <= 0.10; and no collapse: auroc at 120, 240, 600 s at most 0.03 below the
60 s value of the same world and seed (read two ways here: across the drives laid out for
each duration, and within one drive, `decline`).
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

DEV = ("park", "meadow")
TEST = ("photo", "forest")
FPS = 5.0
ROLLING = 5  # in-run AUROC: rolling mean over this many labelled frames
REAL_IMAGES = Path(__file__).resolve().parents[1] / "tests" / "assets" / "wvn_assets"


def evaluate(world: str, seed: int, duration: int, work: Path, config: str = "offline", overrides=(),
             fps: float = FPS, recordings: Path | None = None, snapshots=()) -> dict:
    """Simulate, learn on the replay, predict the held-out views, fit the references; one row.

    `recordings`: a folder of simulated recordings to reuse (and to add to), so that several
    configs are compared on the very same drives without simulating them again.
    `snapshots`: seconds into this drive at which the model of that moment also predicts the
    held-out views (the replay stops there and resumes, bit for bit): `within` in the row.
    """
    from wvn_plugins.config import load_config
    from wvn_plugins.runtime.predict import predict_folder
    from wvn_plugins.runtime.replay import resume_replay, run_replay
    from wvn_plugins.data.sim import simulate

    folder = work / f"{world}_seed{seed}_{duration}s"
    name = f"{world}_seed{seed}_{duration}s_{fps:g}fps"
    recording = (recordings or folder) / (name if recordings else "recording")
    if not (recording / "heldout" / "classes.yaml").is_file():  # written last: a complete recording
        shutil.rmtree(recording, ignore_errors=True)
        simulate(recording, world=world, seed=seed, duration=duration, fps=fps)
    began = time.monotonic()
    within = {}
    stops = sorted(t for t in set(snapshots) if 0 < t < duration)
    for i, stop in enumerate(stops):
        if i == 0:
            run_replay(load_config(config, list(overrides)), recording, folder / "run", progress=False, stop_at=stop)
        else:
            resume_replay(folder / "run", progress=False, stop_at=stop)
        within[stop] = predict_folder(folder / "run/model.pt", recording / "heldout/images", folder / f"predict_{stop}s",
                                      labels=recording / "heldout/labels", progress=False)["auroc"]
    if stops:
        metrics = resume_replay(folder / "run", progress=False)
    else:
        metrics = run_replay(load_config(config, list(overrides)), recording, folder / "run", progress=False)
    replay_s = time.monotonic() - began
    result = predict_folder(folder / "run/model.pt", recording / "heldout/images", folder / "predict",
                            labels=recording / "heldout/labels", progress=False)
    threshold = result["threshold"]
    below = below_threshold(folder / "predict", recording / "heldout", threshold)
    references = reference_aurocs(folder / "run", recording)
    walks = first_walks(recording, world, seed, duration)
    training = metrics["training"]
    return {"world": world, "split": "dev" if world in DEV else "test" if world in TEST else "other",
            "seed": seed, "duration": duration, "auroc": result["auroc"], "accuracy": result["accuracy"],
            "threshold": threshold, **below, **references,
            "of_ceiling": result["auroc"] / references["ceiling"] if references["ceiling"] else None,
            "drop": largest_drop(metrics["evaluation"].get("auroc", [])),
            "drop_walked": drop_after_walks(metrics["evaluation"], walks), "walked_at": walks,
            "threshold_spread": spread(training.get("threshold", [])),
            "within": {**within, duration: result["auroc"]} if within else None,
            "decline": decline(within, result["auroc"]),
            "steps": training["steps"], "replay_s": round(replay_s, 1)}


def decline(within: dict, final: float) -> float | None:
    """How far the held-out AUROC of one drive fell below its value at the first snapshot, later on (>= 0)."""
    if not within:
        return None
    first = within[min(within)]
    return max(0.0, first - min([v for t, v in within.items() if t != min(within)] + [final]))


def below_threshold(predictions: Path, heldout: Path, threshold: float) -> dict:
    """Shares of the low-traction ground's and the obstacles' held-out pixels predicted below the threshold."""
    from wvn_plugins.runtime.demo import heldout_by_class
    from wvn_plugins.data.worlds import LOW_TRACTION, OBSTACLE, read_classes

    by_class = heldout_by_class(predictions, heldout)
    table = read_classes(heldout)
    out = {}
    for key, role in (("low_below", LOW_TRACTION), ("obstacle_below", OBSTACLE)):
        values = [by_class[c] for c, spec in table.items() if spec["role"] == role and c in by_class]
        out[key] = float(np.mean(np.concatenate(values) < threshold)) if values else None
    return out


def largest_drop(aurocs: list[float], reached: float = 0.8, window: int = ROLLING) -> float | None:
    """Largest fall of the rolling-mean AUROC below its running maximum, after it first reached `reached`."""
    if len(aurocs) < window:
        return None
    smooth = np.convolve(aurocs, np.ones(window) / window, mode="valid")
    first = np.flatnonzero(smooth >= reached)
    if not len(first):
        return None
    after = smooth[first[0]:]
    return float(np.max(np.maximum.accumulate(after) - after))


def first_walks(recording: Path, world: str, seed: int, duration: float, hold: float = 1.0) -> dict[str, float]:
    """When the robot first stood on each kind of ground of its drive for `hold` s running: the class under
    its base in the simulated world (`wvn sim`'s layout for this seed and duration), by class name."""
    from wvn_plugins.data.recording import Recording
    from wvn_plugins.data.sim import make_world
    from wvn_plugins.data.worlds import family

    states = [s for s in Recording(recording).states() if s.T_world_base is not None]
    if not states:
        return {}
    times = np.array([s.t for s in states])
    ground = make_world(seed, float(duration), world).terrain(np.array([s.T_world_base.matrix[:2, 3] for s in states]))
    names = family(world).class_table()
    walks = {}
    for cls in np.unique(ground):
        on = np.r_[False, ground == cls, False]
        starts, ends = np.flatnonzero(on[1:] & ~on[:-1]), np.flatnonzero(on[:-1] & ~on[1:]) - 1
        long = [a for a, b in zip(starts, ends) if times[b] - times[a] >= hold]
        if long:
            walks[names[int(cls)]["name"]] = float(times[long[0]])
    return walks


def drop_after_walks(evaluation: dict, walks: dict[str, float], settle: float = 3.0) -> float | None:
    """`largest_drop` over the in-run frames from `settle` s after the robot first walked the last of its
    drive's kinds of ground (None when nothing was walked or nothing is left)."""
    if not walks:
        return None
    start = max(walks.values()) + settle
    return largest_drop([a for t, a in zip(evaluation.get("t", []), evaluation.get("auroc", [])) if t >= start])


def spread(values: list[float]) -> float | None:
    """p95 - p5 of the second half of a curve."""
    half = np.asarray(values[len(values) // 2:], dtype=float)
    return float(np.percentile(half, 95) - np.percentile(half, 5)) if len(half) else None


def reference_aurocs(run: Path, recording: Path) -> dict:
    """The GT-trained ceiling and the walked-only nearest-neighbour reference, on the held-out views.

    Both use the run's own mission nodes (from its checkpoint): their segment embeddings
    are the features and segments the learner had; the held-out views go through the same
    backbone and subsampler, and each segment's score is painted over its pixels.
    """
    import cv2
    import torch
    from sklearn.ensemble import RandomForestClassifier

    from wvn_builtins.inference.segment import nearest_segment
    from wvn_plugins.core import checkpoint
    from wvn_plugins.config import validate
    from wvn_plugins.report.evaluate import LabelScore
    from wvn_plugins.learning.mission import MissionGraph
    from wvn_plugins.pipeline.build import build_pipeline
    from wvn_plugins.plugin.registry import get_registry
    from wvn_plugins.data.recording import Recording

    saved = checkpoint.load(run / "checkpoint.pt", "wvn-mission")
    config = validate(saved["config"], "benchmark", get_registry())
    mission = MissionGraph.from_state_dict(saved["learner"]["mission"], config.mission)
    rec = Recording(recording, lenient=True)
    walked, features, truth = [], [], []
    for node in mission.nodes:
        embeddings, segments = node.embeddings.numpy(), node.segments
        walked.append(embeddings[node.labels.numpy() > 0])
        label = cv2.resize(rec.label_for(node.camera, node.t), segments.shape[::-1], interpolation=cv2.INTER_NEAREST)
        inside, n = segments >= 0, len(embeddings)
        yes = np.bincount(segments[inside], weights=label[inside] == 255, minlength=n)
        no = np.bincount(segments[inside], weights=label[inside] == 0, minlength=n)
        keep = yes + no > 0
        features.append(embeddings[keep])
        truth.append(yes[keep] > no[keep])
    x, y = np.concatenate(features), np.concatenate(truth)
    forest = RandomForestClassifier(100, min_samples_leaf=2, n_jobs=1, random_state=0).fit(x, y) \
        if 0 < y.sum() < len(y) else None
    memory = torch.from_numpy(np.concatenate(walked))

    pipeline = build_pipeline(config)
    ceiling, nearest = LabelScore(), LabelScore()
    try:
        for path in sorted((recording / "heldout/images").glob("*.png")):
            image = cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)
            label = cv2.imread(str(recording / "heldout/labels" / path.name), cv2.IMREAD_UNCHANGED)
            segments = pipeline.extractor(image, str(path)).segments
            ids = nearest_segment(segments.map.numpy())

            def paint(per_segment):
                return cv2.resize(per_segment.astype(np.float32)[ids], image.shape[1::-1],
                                  interpolation=cv2.INTER_LINEAR)

            if forest is not None:
                ceiling.add(paint(forest.predict_proba(segments.embeddings.numpy())[:, 1]), label)
            distance = torch.cdist(segments.embeddings, memory).min(dim=1).values if len(memory) else None
            if distance is not None:
                nearest.add(paint(-distance.numpy()), label)
    finally:
        pipeline.close()
    return {"ceiling": ceiling.auroc(), "walked_nn": nearest.auroc()}


def real_overlays(model: Path, out: Path, images: Path = REAL_IMAGES) -> list[Path]:
    """Overlays of the shipped real camera images as the model sees them (no labels: nothing to score)."""
    import cv2

    from wvn_plugins.runtime.predict import predict_folder

    staging = Path(tempfile.mkdtemp())
    try:
        for path in sorted(images.glob("*.png")):
            image = cv2.imread(str(path))
            if image.shape[1] > 640:  # the 1440 x 1080 photographs: the camera size the others have
                image = cv2.resize(image, (299, 224), interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(staging / path.name), image)
        predict_folder(model, staging, staging / "predicted", overlays=True, progress=False)
        out.mkdir(parents=True, exist_ok=True)
        written = []
        for overlay in sorted((staging / "predicted").glob("*_overlay.png")):
            written.append(out / f"real_{overlay.name}")
            shutil.copyfile(overlay, written[-1])
        return written
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def table(rows: list[dict]) -> str:
    """Per world and duration over the seeds: min and mean of each figure."""
    def fmt(values, digits=3):
        values = [v for v in values if v is not None and not (isinstance(v, float) and math.isnan(v))]
        return f"{min(values):.{digits}f} / {np.mean(values):.{digits}f}" if values else "-"

    lines = ["| world (split) | demo s | seeds | AUROC min / mean | of ceiling | ceiling | walked-NN ref. | "
             "accuracy | low-traction below | obstacles below | in-run drop (max) | once all walked (max) | threshold spread |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for world in dict.fromkeys(r["world"] for r in rows):
        for duration in sorted({r["duration"] for r in rows if r["world"] == world}):
            sel = [r for r in rows if r["world"] == world and r["duration"] == duration]
            drops = [r["drop"] for r in sel if r["drop"] is not None]
            walked = [r["drop_walked"] for r in sel if r.get("drop_walked") is not None]
            lines.append(
                f"| {world} ({sel[0]['split']}) | {duration} | {len(sel)} | {fmt([r['auroc'] for r in sel])} | "
                f"{fmt([r['of_ceiling'] for r in sel], 2)} | {fmt([r['ceiling'] for r in sel])} | "
                f"{fmt([r['walked_nn'] for r in sel])} | {fmt([r['accuracy'] for r in sel])} | "
                f"{fmt([r['low_below'] for r in sel], 2)} | {fmt([r['obstacle_below'] for r in sel], 2)} | "
                f"{f'{max(drops):.3f}' if drops else '-'} | {f'{max(walked):.3f}' if walked else '-'} | "
                f"{fmt([r['threshold_spread'] for r in sel])} |")
    within = [r for r in rows if r.get("within")]
    if within:
        times = sorted({int(t) for r in within for t in r["within"]})
        lines += ["", "Within one drive (the same world and held-out views; AUROC min / mean over the seeds):", "",
                  "| world (split) | drive s | seeds | " + " | ".join(f"at {t} s" for t in times) + " | decline (max) |",
                  "| --- | --- | --- | " + " | ".join("---" for _ in times) + " | --- |"]
        for world in dict.fromkeys(r["world"] for r in within):
            for duration in sorted({r["duration"] for r in within if r["world"] == world}):
                sel = [r for r in within if r["world"] == world and r["duration"] == duration]
                at = [fmt([r["within"].get(t, r["within"].get(str(t))) for r in sel]) for t in times]
                lines.append(f"| {world} ({sel[0]['split']}) | {duration} | {len(sel)} | " + " | ".join(at)
                             + f" | {max(r['decline'] for r in sel):.3f} |")
    return "\n".join(lines)


def verdicts(rows: list[dict]) -> list[str]:
    """The issue's targets, each with what was measured."""
    out = []
    test = [r for r in rows if r["split"] == "test"]
    first = [r for r in test if r["duration"] == min((x["duration"] for x in test), default=0)]
    if first:
        worst = min(first, key=lambda r: r["auroc"])
        out.append(f"test AUROC >= 0.90 after {first[0]['duration']} s: {'met' if worst['auroc'] >= 0.9 else 'NOT met'}"
                   f" (lowest {worst['auroc']:.3f}, {worst['world']} seed {worst['seed']})")
        worst = min(first, key=lambda r: r["of_ceiling"] or 0)
        out.append(f"test AUROC >= 90 % of the ceiling: {'met' if (worst['of_ceiling'] or 0) >= 0.9 else 'NOT met'}"
                   f" (lowest {worst['of_ceiling'] or 0:.2f}, {worst['world']} seed {worst['seed']})")
    drops = [r for r in rows if r["drop"] is not None]
    if drops:
        worst = max(drops, key=lambda r: r["drop"])
        out.append(f"in-run drop <= 0.10: {'met' if worst['drop'] <= 0.10 else 'NOT met'} (largest {worst['drop']:.3f}, "
                   f"{worst['world']} seed {worst['seed']}, {worst['duration']} s)")
        walked = [r for r in drops if r.get("drop_walked") is not None]
        if walked:  # a reading of the same target, not a second one: what is left once every ground was walked
            worst = max(walked, key=lambda r: r["drop_walked"])
            out.append(f"  of which once every ground of the drive was walked: largest {worst['drop_walked']:.3f} "
                       f"({worst['world']} seed {worst['seed']}, {worst['duration']} s)")
    base = {(r["world"], r["seed"]): r["auroc"] for r in rows if r["duration"] == 60}
    falls = [(base[(r["world"], r["seed"])] - r["auroc"], r) for r in rows
             if r["duration"] > 60 and (r["world"], r["seed"]) in base]
    if falls:
        fall, worst = max(falls, key=lambda f: f[0])
        out.append(f"no collapse (longer demos at most 0.03 below 60 s): {'met' if fall <= 0.03 else 'NOT met'} "
                   f"(largest fall {fall:.3f}, {worst['world']} seed {worst['seed']}, {worst['duration']} s)")
    declines = [r for r in rows if r.get("decline") is not None]
    if declines:
        worst = max(declines, key=lambda r: r["decline"])
        out.append(f"no collapse within a drive (later snapshots at most 0.03 below the first): "
                   f"{'met' if worst['decline'] <= 0.03 else 'NOT met'} (largest {worst['decline']:.3f}, "
                   f"{worst['world']} seed {worst['seed']}, {worst['duration']} s drive: "
                   + ", ".join(f"{t} s {v:.3f}" for t, v in worst["within"].items()) + ")")
    return out


def _job(args) -> dict:
    world, seed, duration, work, config, overrides, fps, recordings, snapshots = args
    import torch

    torch.set_num_threads(1)  # the workers share the cores
    return evaluate(world, seed, duration, Path(work), config, overrides, fps, recordings and Path(recordings),
                    snapshots)


def main(worlds=DEV + TEST, seeds=(0, 1, 2, 3, 4), durations=(60, 120, 240, 600), config: str = "offline",
         overrides=(), fps: float = FPS, workers: int = 1, keep: str | None = None, json_out: str | None = None,
         real: str | None = None, recordings: str | None = None, snapshots=()) -> list[dict]:
    """One row per world, seed and duration; `keep`: write everything into this (new) folder."""
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(keep or tmp)
        jobs = [(w, s, int(d), str(work), config, tuple(overrides), fps, recordings, tuple(snapshots))
                for w in worlds for s in seeds for d in sorted(durations, reverse=True)]  # long ones first
        rows = []
        with ProcessPoolExecutor(workers) as pool:
            for row in pool.map(_job, jobs):
                rows.append(row)
                print(f"{row['world']} seed {row['seed']}, {row['duration']} s: AUROC {row['auroc']:.3f} "
                      f"(ceiling {row['ceiling']:.3f}), drop {row['drop']}, {row['replay_s']:.0f} s replay",
                      file=sys.stderr, flush=True)
        rows.sort(key=lambda r: (r["split"], r["world"], r["duration"], r["seed"]))
        if real and "photo" in worlds:
            photo = [r for r in rows if r["world"] == "photo"]
            pick = max(photo, key=lambda r: (r["seed"] == min(x["seed"] for x in photo), r["duration"] == 120))
            model = work / f"photo_seed{pick['seed']}_{pick['duration']}s" / "run/model.pt"
            for path in real_overlays(model, Path(real)):
                print(f"wrote {path}", file=sys.stderr)
    print(table(rows))
    print("\n".join(f"- {v}" for v in verdicts(rows)))
    if json_out:
        Path(json_out).write_text(json.dumps(rows, indent=1))
    return rows


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--split", choices=["dev", "test", "all"], default="all")
    parser.add_argument("--worlds", nargs="+", help="world families (overrides --split)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--durations", type=int, nargs="+", default=[60, 120, 240, 600], help="seconds of demonstration")
    parser.add_argument("--fps", type=float, default=FPS, help="camera frames per second of the simulated drives")
    parser.add_argument("--config", default="offline", help="preset name or YAML file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--workers", type=int, default=1, help="runs in parallel (one torch thread each)")
    parser.add_argument("--keep", help="write everything here (a new folder) instead of a temporary one")
    parser.add_argument("--json", dest="json_out", help="also write the rows to this JSON file")
    parser.add_argument("--recordings", help="reuse (and keep) the simulated recordings in this folder")
    parser.add_argument("--snapshots", type=int, nargs="+", default=[], metavar="S",
                        help="also score each drive's model at these seconds into it (within-drive decline)")
    parser.add_argument("--real-overlays", dest="real", metavar="DIR",
                        help="with photo: overlays of the shipped real camera images by a photo-trained model")
    args = parser.parse_args()
    chosen = args.worlds or {"dev": DEV, "test": TEST, "all": DEV + TEST}[args.split]
    main(chosen, args.seeds, args.durations, args.config, args.overrides, args.fps, args.workers, args.keep,
         args.json_out, args.real, args.recordings, args.snapshots)
