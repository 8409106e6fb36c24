"""The simulator's world families side by side -> docs/img/worlds.png, and what a frame of each costs.

    .venv/bin/python benchmarks/sim_worlds.py [--seed S] [--out PNG]

One row per family (a 60 s drive of seed S): the drive's frame 2 s before it reaches the
low-traction crossing and a held-out view facing low-traction ground, each beside its label
image (white traversable, black untraversable, grey ignored). Then the render time of a
320x240 frame per family: the median over 3 rounds of the mean over 30 poses of the drive,
the families interleaved so that a load on the machine falls on all of them alike.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from wvn_plugins.data import sim
from wvn_plugins.data.worlds import FAMILIES

ROOT = Path(__file__).resolve().parent.parent


def panels(world: str, seed: int, work: Path) -> np.ndarray:
    """The row of one family: drive frame, its label, held-out view, its label (RGB, 240 high)."""
    scene = sim.make_world(seed, 60.0, world)
    camera = sim.front_camera()
    states = sim.drive(scene, 60.0, 50.0, 1.0, np.random.default_rng([seed, 1]))
    low = np.isin(scene.terrain(states[:, 1:3]), FAMILIES[world].low_traction)
    t, x, y, yaw = states[max(int(np.argmax(low)) - 100, 0), :4]
    image, label, _ = sim.render(scene, camera, sim.base_pose(x, y, yaw) @ camera.T_base_camera,
                                 np.random.default_rng(0), t)
    out = sim.simulate(work / world, world=world, seed=seed, duration=60.0, fps=0.2, heldout=2)
    view = cv2.cvtColor(cv2.imread(str(out / "heldout/images/0001.png")), cv2.COLOR_BGR2RGB)  # facing low traction
    view_label = cv2.imread(str(out / "heldout/labels/0001.png"), cv2.IMREAD_UNCHANGED)
    grey = [np.repeat(lab[..., None], 3, 2) for lab in (label, view_label)]
    row = np.hstack([image, grey[0], view, grey[1]])
    cv2.putText(row, world, (8, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (255, 255, 255), 3, cv2.LINE_AA)
    cv2.putText(row, world, (8, 28), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (20, 20, 20), 1, cv2.LINE_AA)
    return row


def frame_times(seed: int, rounds: int = 3, poses: int = 30) -> dict[str, float]:
    """Milliseconds per 320x240 frame (noise included), per family."""
    camera = sim.front_camera()
    scenes = {}
    for world in FAMILIES:
        scene = sim.make_world(seed, 60.0, world)
        states = sim.drive(scene, 60.0, 50.0, 1.0, np.random.default_rng(0))[:: 3000 // poses]
        scenes[world] = scene, [(s[0], sim.base_pose(*s[1:4]) @ camera.T_base_camera) for s in states]
        sim.render(scene, camera, scenes[world][1][0][1])  # materials built outside the timing
    times: dict[str, list[float]] = {world: [] for world in FAMILIES}
    for _ in range(rounds):
        for world, (scene, views) in scenes.items():
            began = time.perf_counter()
            for k, (t, T) in enumerate(views):
                sim.render(scene, camera, T, np.random.default_rng(k), t)
            times[world].append(1000 * (time.perf_counter() - began) / len(views))
    return {world: statistics.median(ms) for world, ms in times.items()}


def main(seed: int = 0, out: Path = ROOT / "docs/img/worlds.png") -> dict[str, float]:
    with tempfile.TemporaryDirectory() as work:
        figure = np.vstack([panels(world, seed, Path(work)) for world in FAMILIES])
    cv2.imwrite(str(out), cv2.cvtColor(figure, cv2.COLOR_RGB2BGR))
    return frame_times(seed)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=ROOT / "docs/img/worlds.png")
    args = parser.parse_args()
    times = main(args.seed, args.out)
    print(f"wrote {args.out}\n| world | ms per 320x240 frame | x park |\n| --- | --- | --- |")
    for world, ms in times.items():
        print(f"| {world} | {ms:.1f} | {ms / times['park']:.2f} |")
