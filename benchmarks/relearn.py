"""Learning settings compared in seconds, on the mission nodes of runs already made (no backbone, no replay).

    .venv/bin/python benchmarks/relearn.py RUN_DIR RECORDING [--set learning.KEY=VALUE ...]
        [--at 60 120 240] [--lag 2]
    from benchmarks.relearn import relearn; row = relearn(run, recording, {"k_sigma": 3.0})

A finished `wvn run` keeps its mission graph in RUN_DIR/checkpoint.pt: every node's
segment embeddings and its final labels. This trains a fresh `Trainer` with other
learning settings on those nodes as the replay would (the same rate, `train_rate` steps a
recording second, each node available `lag` seconds after its frame) and scores the
recording's held-out views segment-wise, as `segment` inference does, at the `--at`
seconds and at the end. The held-out views' segments are computed once, with the run's own
backbone and subsampler, and kept in RECORDING/heldout/relearn_segments.pt.

It is an approximation, and says so in every row: a node here has its *final* labels from
the start (in the replay, footprints walked later label it later), and no in-run
evaluation or threshold curve is made. It separates one learning setting's effect from
the rest in a minute instead of a replay's five; what it suggests is confirmed by
`benchmarks/quality.py` (docs/learning.md reports both, each named).
"""

from __future__ import annotations

import argparse
import bisect
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from wvn_builtins.inference.segment import nearest_segment
from wvn_plugins.config import LearningConfig, validate
from wvn_plugins.config import _yaml_value as yaml_value  # the value rule of `wvn run --set`
from wvn_plugins.core.errors import ConfigError
from wvn_plugins.core import checkpoint
from wvn_plugins.learning.mission import MissionGraph
from wvn_plugins.learning.trainer import Trainer
from wvn_plugins.plugin.registry import get_registry
from wvn_plugins.report.evaluate import LabelScore

HELD = "relearn_segments.pt"


def load_run(run: Path):
    """The run's config and its mission graph (learning keys this version lacks are dropped)."""
    saved = checkpoint.load(Path(run) / "checkpoint.pt", "wvn-mission")
    raw = saved["config"]
    raw["learning"] = {k: v for k, v in raw["learning"].items() if k in LearningConfig.model_fields}
    config = validate(raw, f"config saved in {run}", get_registry())
    return config, MissionGraph.from_state_dict(saved["learner"]["mission"], config.mission)


def heldout_segments(config, recording: Path) -> list[dict]:
    """Per held-out view: its segment embeddings, pixel -> segment ids, labels and class ids (cached)."""
    cache = Path(recording) / "heldout" / HELD
    if cache.is_file():
        return torch.load(cache, weights_only=False)
    from wvn_plugins.pipeline.build import build_pipeline

    pipeline, views = build_pipeline(config), []
    try:
        for path in sorted((Path(recording) / "heldout/images").glob("*.png")):
            bgr = cv2.imread(str(path))
            if bgr is None:
                raise SystemExit(f"{path} does not decode; expected a held-out view as `wvn sim` writes")
            image = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            segments = pipeline.extractor(image, str(path)).segments
            views.append({"embeddings": segments.embeddings.clone(), "ids": nearest_segment(segments.map.numpy()),
                          "size": image.shape[1::-1],
                          "labels": cv2.imread(str(Path(recording) / "heldout/labels" / path.name), cv2.IMREAD_UNCHANGED),
                          "classes": cv2.imread(str(Path(recording) / "heldout/classes" / path.name), cv2.IMREAD_UNCHANGED)})
    finally:
        pipeline.close()
    torch.save(views, cache)
    return views


def score(model, views: list[dict]) -> tuple[float | None, dict[int, float]]:
    """Held-out AUROC of the model's segment scores, and the median score of each class."""
    labelled = LabelScore()
    by_class: dict[int, list[np.ndarray]] = {}
    for view in views:
        trav, _ = model.score(view["embeddings"])
        image = cv2.resize(trav.numpy().astype(np.float32)[view["ids"]], view["size"], interpolation=cv2.INTER_LINEAR)
        labelled.add(image, view["labels"])
        if view["classes"] is not None:
            for c in np.unique(view["classes"]):
                by_class.setdefault(int(c), []).append(image[view["classes"] == c])
    return labelled.auroc(), {c: float(np.median(np.concatenate(v))) for c, v in by_class.items()}


def relearn(run, recording, learning: dict | None = None, at=(), lag: float = 2.0) -> dict:
    """Train afresh on the run's mission nodes with `learning` overriding its learning settings; one row."""
    config, mission = load_run(Path(run))
    settings = LearningConfig(**{**config.learning.model_dump(), **(learning or {})})
    nodes = sorted((n for n in mission.nodes if n.valid), key=lambda n: n.t)
    if not nodes:
        raise SystemExit(f"{run}: the mission has no node with a traversed segment; nothing to learn from")
    views = heldout_segments(config, Path(recording))
    trainer = Trainer(nodes[0].embeddings.shape[1], settings)
    t0, t_end = min(n.t for n in mission.nodes), max(n.t for n in mission.nodes)
    available = [n.t + lag for n in nodes]  # sorted, as the nodes are: the first bisect of them are in
    pending, curve, k = sorted(at), {}, 0
    while (t := t0 + k / settings.train_rate) <= t_end:
        if pending and t - t0 >= pending[0]:
            curve[pending.pop(0)] = score(trainer.model, views)[0]
        trainer.step(nodes[:bisect.bisect_right(available, t)], t)
        k += 1
    auroc, medians = score(trainer.model, views)
    return {"run": str(run), "learning": learning or {}, "auroc": auroc, "at": curve, "class_medians": medians,
            "threshold": trainer.model.threshold.item(), "steps": trainer.steps,
            "approximation": f"final labels, each node {lag:g} s after its frame"}


def parse_overrides(items: list[str]) -> dict:
    """`--set learning.KEY=VALUE` items as {KEY: value}, each value read as `wvn run --set` reads it (YAML:
    3, null, [1, 2], a name such as tau or nearest as the string)."""
    overrides = {}
    for item in items:
        key, _, value = item.partition("=")
        if not key.startswith("learning.") or not value:
            raise ValueError(f"--set {item}: expected learning.KEY=VALUE (a learning setting, docs/learning.md)")
        overrides[key.removeprefix("learning.")] = yaml_value(value, item)
    return overrides


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", help="a finished `wvn run` folder (its checkpoint.pt)")
    parser.add_argument("recording", help="the recording it ran on, with heldout/ (as `wvn sim` writes)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="learning.KEY=VALUE")
    parser.add_argument("--at", type=float, nargs="*", default=[], help="also score at these seconds into the run")
    parser.add_argument("--lag", type=float, default=2.0, help="seconds from a node's frame to its first use")
    args = parser.parse_args()
    torch.set_num_threads(1)
    try:
        overrides = parse_overrides(args.overrides)
    except (ValueError, ConfigError) as error:  # a key that is no learning setting, a value that is no YAML
        parser.error(str(error))
    row = relearn(args.run, args.recording, overrides, args.at, args.lag)
    print(json.dumps(row, indent=1), file=sys.stdout)
