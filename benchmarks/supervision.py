"""Cost of one footprint update as the mission grows, and memory per mission node.

The robot walks a circle whose circumference grows with the mission (one node per
d_mis = 0.2 m), so every mission has the same local neighbourhood: with a spatial index
the update cost must not depend on how many nodes lie elsewhere. After N nodes are
built, the robot walks on for 10 m and each footprint update (supervision graph add +
reprojection into the mission graph) is timed. Segment maps are SLIC superpixels
(~100) of a real forest-trail image at 224 x 224; embeddings are E = 384 (DINO ViT-S).

    .venv/bin/python benchmarks/supervision.py [--sizes 100 1000 10000]

`main()` returns the table rows as dicts (for benchmarks/run_all.py).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from skimage.segmentation import slic

from wvn_plugins.config import MissionConfig, SupervisionConfig
from wvn_plugins.core.geometry import Pose
from wvn_plugins.learning.mission import MissionGraph
from wvn_plugins.learning.supervision import SupervisionGraph
from wvn_plugins.core.types import CameraInfo, ScoredState, Segments

IMAGE = Path(__file__).resolve().parent.parent / "tests/assets/wvn_assets/mountain_bike_trail_raw.png"  # WVN release assets, MIT
SIZE = (224, 224)
EMBEDDING_DIM = 384
SPEED = 1.0  # m/s
D_SUP, D_MIS = 0.1, 0.2


def front_camera() -> CameraInfo:
    """A 299 x 224 camera 0.6 m above the base, pitched down 20 degrees (values like ANYmal's)."""
    pitch = math.radians(20)
    c, s = math.cos(pitch), math.sin(pitch)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = (0, -1, 0), (-s, 0, -c), (c, 0, -s), (0.3, 0, 0.6)
    K = np.array([[220.0, 0, 149.5], [0, 220.0, 111.5], [0, 0, 1]])
    return CameraInfo("front", 299, 224, K, Pose(m))


def frame_data() -> tuple[np.ndarray, Segments]:
    """One real image resized for the backbone, its SLIC segments and random embeddings."""
    rgb = cv2.cvtColor(cv2.imread(str(IMAGE)), cv2.COLOR_BGR2RGB)
    image = cv2.resize(rgb, SIZE[::-1], interpolation=cv2.INTER_AREA)
    segments = slic(image, n_segments=100, compactness=10.0, start_label=0)
    n = int(segments.max()) + 1
    embeddings = torch.randn(n, EMBEDDING_DIM, generator=torch.Generator().manual_seed(0))
    return image, Segments(torch.from_numpy(segments), embeddings)


def on_circle(s: float, radius: float) -> Pose:
    """Base pose after s metres along a counter-clockwise circle, facing along it."""
    a = s / radius
    yaw = a + math.pi / 2
    return Pose.from_xyz_quat([radius * math.cos(a), radius * math.sin(a), 0.0], [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)])


def run(n_nodes: int, image: np.ndarray, segments: Segments, walk_on: float = 10.0) -> dict:
    camera = front_camera()
    radius = (n_nodes + walk_on / D_MIS + 10) * D_MIS / (2 * math.pi)  # the walk never closes the loop
    supervision = SupervisionGraph(SupervisionConfig(), footprint_width=0.3)
    mission = MissionGraph(MissionConfig())
    s, step = 0.0, D_SUP / 2
    timings, in_range, painted = [], [], []
    build_start = time.perf_counter()
    while len(mission) < n_nodes or s < n_nodes * D_MIS + walk_on:
        t, pose = s / SPEED, on_circle(s, radius)
        timed = len(mission) >= n_nodes
        start = time.perf_counter()
        footprints = supervision.add(ScoredState(t, pose, 0.9))
        changed = sum(mission.reproject(fp) for fp in footprints)
        if timed and footprints:
            timings.append((time.perf_counter() - start) * 1e3)
            in_range.append(len(mission.nodes_in_range(footprints[0].centre)))
            painted.append(changed)
        if len(mission) < n_nodes or timed:
            mission.add(t, camera, pose, image, segments, track=supervision.footprints)
        if len(mission) == n_nodes and not timed:
            build_s = time.perf_counter() - build_start
        s += step
    released = [node for node in mission.nodes if node.image is None]
    fresh = [node for node in mission.nodes if node.image is not None]
    painted_released = [node for node in released if node._supervision is not None]
    kB = lambda nodes: round(np.mean([n.nbytes for n in nodes]) / 1e3, 1) if nodes else None  # noqa: E731
    return {
        "nodes": n_nodes,
        "segments": segments.count,
        "build_s": round(build_s, 2),
        "update_ms_median": round(float(np.median(timings)), 3),
        "update_ms_p95": round(float(np.percentile(timings, 95)), 3),
        "nodes_in_range": round(float(np.mean(in_range)), 1),
        "nodes_painted": round(float(np.mean(painted)), 1),
        "kB_per_node_released": kB(released),  # None: the mission is younger than image_max_age
        "kB_per_node_released_painted": kB(painted_released),
        "kB_per_node_with_image": kB(fresh),
        "kB_embeddings_per_node": round(segments.embeddings.nelement() * 4 / 1e3, 1),
    }


def main(sizes=(100, 1000, 10000)) -> list[dict]:
    image, segments = frame_data()
    return [run(n, image, segments) for n in sizes]


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 1000, 10000])
    rows = main(parser.parse_args().sizes)
    columns = list(rows[0])
    print("  ".join(f"{c:>{max(len(c), 8)}}" for c in columns))
    for row in rows:
        print("  ".join(f"{'-' if row[c] is None else row[c]:>{max(len(c), 8)}}" for c in columns))
