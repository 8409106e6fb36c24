"""Milliseconds per training step: 8 nodes x ~100 segments, E = 384 (docs/learning.md, at 10 Hz).

    .venv/bin/python benchmarks/training.py            # torch's default threads and 1 thread
    from benchmarks.training import main; rows = main()

Median and 90th percentile over `steps` steps after `warmup`, whole `Trainer.step`
(sampling, forward, losses, confidence, ROC threshold, backward, Adam) with the ROC over
this batch and over the latest 20 (`learning.threshold_window`), and the ROC threshold of
one batch alone. The budget is 10 ms a step: 10 % of one core at 10 Hz.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import torch

from wvn_plugins.config import LearningConfig
from wvn_plugins.learning.trainer import Trainer, select_threshold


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


def main(steps: int = 300, warmup: int = 50, threads=(None, 1), dim: int = 384, windows=(1, 20)) -> list[dict]:
    """`windows`: learning.threshold_window values (1: this batch's ROC alone, the default; 20: the offline preset's)."""
    nodes = make_nodes(dim=dim)
    default_threads = torch.get_num_threads()
    rows = []
    try:
        for n in threads:
            torch.set_num_threads(n or default_threads)
            parts = []
            for window in windows:
                trainer = Trainer(dim, LearningConfig(threshold_window=window))
                parts.append(("step", window, _timed(lambda: trainer.step(nodes), steps, warmup)))
            x = torch.cat([node.embeddings for node in nodes[:8]])
            traversed = torch.cat([node.labels for node in nodes[:8]]) > 0
            trav, conf = trainer.model.score(x)
            parts.append(("threshold", 1, _timed(lambda: select_threshold(trav, traversed, conf, 0.15), steps, warmup)))
            for part, window, ms in parts:
                rows.append({
                    "part": part,
                    "threshold_window": window,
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
    print(f"{'part':<10} {'window':>6} {'threads':>7} {'median ms':>10} {'p90 ms':>8} {'segments':>9} {'load':>5}")
    for row in main():
        print(f"{row['part']:<10} {row['threshold_window']:>6} {row['threads']:>7} {row['median_ms']:>10.3f} "
              f"{row['p90_ms']:>8.3f} "
              f"{row['segments']:>9} {row['load_avg']:>5}")
