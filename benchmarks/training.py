"""Milliseconds per training step: 8 nodes x ~100 segments, E = 384 (docs/learning.md, at 10 Hz).

    .venv/bin/python benchmarks/training.py            # torch's default threads and 1 thread
    from benchmarks.training import main; rows = main()

Median and 90th percentile over `steps` steps after `warmup`, whole `Trainer.step`
(sampling, forward, losses, confidence, ROC threshold, backward, Adam) with the ROC over
this batch and over the latest 20 (`learning.threshold_window`), the `offline` preset's
learning (novelty `nearest`, its memory of 4096 walked segments full, as after ~1 min,
128 of them replayed a step; and without the replay, `learning.memory_replay` 0) at
the preset's own E = 14 (`multiscale`) and, for a DINO backbone, at E = 384 with memories
of 4096 and 1024, the ROC threshold of one batch alone, and one walked segment offered to
a full memory that keeps coverage (`learning.memory_keep`, the offline preset's), which a
step does for each walked segment it sees for the first time (~7 a step in a drive). The budget is 10 ms a step:
10 % of one core at 10 Hz; `budget` marks the rows of a shipped preset's learning.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
import torch

from wvn_plugins.config import LearningConfig, load_config
from wvn_plugins.learning.trainer import Trainer, select_threshold


@dataclass
class Node:
    embeddings: torch.Tensor
    labels: torch.Tensor
    id: int = 0
    t: float = 0.0  # seconds (novelty `nearest` leaves out memories of the same moment)


def make_nodes(count: int = 20, dim: int = 384, seed: int = 0) -> list[Node]:
    g = torch.Generator().manual_seed(seed)
    nodes = []
    for _ in range(count):
        n = int(torch.randint(90, 111, (1,), generator=g))
        labels = torch.zeros(n)
        walked = n // 5  # a footprint covers a fifth of the segments
        labels[:walked] = 0.5 + 0.5 * torch.rand(walked, generator=g)
        nodes.append(Node(torch.randn(n, dim, generator=g), labels, id=len(nodes), t=0.5 * len(nodes)))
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


def full_memory_trainer(dim: int, memory_size: int, *overrides: str) -> Trainer:
    """The offline preset's learning with its memory of walked segments already full."""
    config = load_config("offline", [f"learning.memory_size={memory_size}", *overrides]).learning
    trainer = Trainer(dim, config)
    g = torch.Generator().manual_seed(1)
    trainer.model.memory.copy_(torch.randn(memory_size, dim, generator=g))
    trainer.model.memory_count.fill_(memory_size)
    trainer.memory.times = -100.0 * torch.rand(memory_size, generator=g, dtype=torch.float64)  # all long ago
    trainer.memory.taus.fill_(1.0)
    trainer.memory.offered_count = memory_size
    return trainer


def _offer(trainer: Trainer):
    """One new walked segment offered to the trainer's full memory per call, as a step offers a node's first
    traversed segment (the first call pays the all-pairs search)."""
    g = torch.Generator().manual_seed(2)
    dim, ids = trainer.model.memory.shape[1], iter(range(10**9))
    def offer():
        node = Node(torch.randn(1, dim, generator=g), torch.ones(1), id=next(ids), t=0.0)
        trainer.memory.offer([node], node.embeddings, node.labels)
    return offer


OFFLINE_DIM = 14  # the `multiscale` backbone's E in the offline preset


def main(steps: int = 300, warmup: int = 50, threads=(None, 1), dim: int = 384, windows=(1, 20),
         memories=(4096, 1024)) -> list[dict]:
    """`windows`: learning.threshold_window values (1: this batch's ROC alone, the default; 20: the offline preset's);
    `memories`: memory sizes of novelty `nearest` at E = `dim` (4096 in the offline preset)."""
    nodes = make_nodes(dim=dim)
    small = make_nodes(dim=OFFLINE_DIM)
    default_threads = torch.get_num_threads()
    rows = []
    try:
        for n in threads:
            torch.set_num_threads(n or default_threads)
            parts = []
            for window in windows:
                trainer = Trainer(dim, LearningConfig(threshold_window=window))
                parts.append(("step", f"window {window}", dim, True, _timed(lambda: trainer.step(nodes), steps, warmup)))
            offline = full_memory_trainer(OFFLINE_DIM, 4096)
            parts.append(("step", "offline preset", OFFLINE_DIM, True, _timed(lambda: offline.step(small), steps, warmup)))
            alone = full_memory_trainer(OFFLINE_DIM, 4096, "learning.memory_replay=0")
            parts.append(("step", "... memory_replay 0", OFFLINE_DIM, False, _timed(lambda: alone.step(small), steps, warmup)))
            for size in memories:
                nearest = full_memory_trainer(dim, size)
                parts.append(("step", f"nearest, memory {size}", dim, False,
                              _timed(lambda: nearest.step(nodes), steps, warmup)))
            for e in (OFFLINE_DIM, dim):  # the offline preset's memory_keep: one walked segment offered, memory full
                offer = _offer(full_memory_trainer(e, 4096))
                parts.append(("offer", "coverage, memory 4096", e, False, _timed(offer, steps, warmup)))
            x = torch.cat([node.embeddings for node in nodes[:8]])
            traversed = torch.cat([node.labels for node in nodes[:8]]) > 0
            trav, conf = Trainer(dim, LearningConfig()).model.score(x)
            threshold = _timed(lambda: select_threshold(trav, traversed, conf, 0.15), steps, warmup)
            parts.append(("threshold", "window 1", dim, False, threshold))
            for part, learning, e, budget, ms in parts:
                rows.append({
                    "part": part,
                    "learning": learning,
                    "dim": e,
                    "budget": budget,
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
    print(f"{'part':<10} {'learning':<22} {'E':>4} {'threads':>7} {'median ms':>10} {'p90 ms':>8} {'segments':>9} {'load':>5}")
    for row in main():
        print(f"{row['part']:<10} {row['learning']:<22} {row['dim']:>4} {row['threads']:>7} {row['median_ms']:>10.3f} "
              f"{row['p90_ms']:>8.3f} "
              f"{row['segments']:>9} {row['load_avg']:>5}")
