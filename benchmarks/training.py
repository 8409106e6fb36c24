"""Milliseconds per training step: 8 nodes x ~100 segments, E = 384 (SPEC section 4 at 10 Hz).

    .venv/bin/python benchmarks/training.py            # torch's default threads and 1 thread
    from benchmarks.training import main; rows = main()

Median and 90th percentile over `steps` steps after `warmup`, whole `Trainer.step`
(sampling, forward, losses, confidence, ROC threshold, backward, Adam), and the ROC
threshold alone. The budget is 10 ms a step: 10 % of one core at 10 Hz.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import torch

from wvn_plugins.config import LearningConfig
from wvn_plugins.learning import Trainer, select_threshold


@dataclass
class Node:
    embeddings: torch.Tensor
    labels: torch.Tensor


def make_nodes(count: int = 20, dim: int = 384, seed: int = 0) -> list[Node]:
    g = torch.Generator().manual_seed(seed)
    nodes = []
    for _ in range(count):
        n = int(torch.randint(90, 111, (1,), generator=g))
        labels = torch.zeros(n)
        walked = n // 5  # a footprint covers a fifth of the segments
        labels[:walked] = 0.5 + 0.5 * torch.rand(walked, generator=g)
        nodes.append(Node(torch.randn(n, dim, generator=g), labels))
    return nodes


def _timed(fn, steps: int, warmup: int) -> np.ndarray:
    for _ in range(warmup):
        fn()
    times = np.empty(steps)
    for i in range(steps):
        start = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - start
    return times * 1e3


def main(steps: int = 300, warmup: int = 50, threads=(None, 1), dim: int = 384) -> list[dict]:
    nodes = make_nodes(dim=dim)
    default_threads = torch.get_num_threads()
    rows = []
    try:
        for n in threads:
            torch.set_num_threads(n or default_threads)
            trainer = Trainer(dim, LearningConfig())
            step_ms = _timed(lambda: trainer.step(nodes), steps, warmup)
            x = torch.cat([node.embeddings for node in nodes[:8]])
            traversed = torch.cat([node.labels for node in nodes[:8]]) > 0
            trav, conf = trainer.model.score(x)
            roc_ms = _timed(lambda: select_threshold(trav, traversed, conf, 0.15), steps, warmup)
            for part, ms in (("step", step_ms), ("threshold", roc_ms)):
                rows.append({
                    "part": part,
                    "threads": torch.get_num_threads(),
                    "median_ms": round(float(np.median(ms)), 3),
                    "p90_ms": round(float(np.percentile(ms, 90)), 3),
                    "steps": steps,
                    "segments": int(x.shape[0]),
                    "load_avg": round(os.getloadavg()[0], 2),  # other work on the machine skews timings
                })
    finally:
        torch.set_num_threads(default_threads)
    return rows


if __name__ == "__main__":
    print(f"{'part':<10} {'threads':>7} {'median ms':>10} {'p90 ms':>8} {'segments':>9} {'load':>5}")
    for row in main():
        print(f"{row['part']:<10} {row['threads']:>7} {row['median_ms']:>10.3f} {row['p90_ms']:>8.3f} "
              f"{row['segments']:>9} {row['load_avg']:>5}")
