"""The traversability model built in one place, and the model file that carries it (model.pt).

`build_model(dim, learning)` is how the trainer, the live feature process and `wvn
predict` all make the network of a config. The model file holds the config it was
trained with, the feature dim E, the weights (with the confidence statistics and the
threshold in its buffers), the training steps and what it learned from. The rest of the
architecture (hidden widths, confidence kind, k_sigma, novelty and memory size) is read
from the config only.

Format versions: 2 (this wvn); 1 (wvn 0.1.0, which also kept a copy of the
architecture beside the config: still read, E taken from it).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..config import Config, LearningConfig, validate
from ..core import checkpoint
from ..core.errors import CheckpointError
from ..core.model import TraversabilityModel

KIND = "wvn-model"
VERSION = 2
READS = (1, 2)


def build_model(dim: int, learning: LearningConfig) -> TraversabilityModel:
    """The network for features of dimension `dim` (E) under a config's learning section."""
    nearest = learning.novelty == "nearest"
    return TraversabilityModel(dim, learning.hidden, learning.confidence, learning.k_sigma, learning.novelty,
                               learning.memory_size if nearest else 0, centre=learning.novelty_centre == "image",
                               scale_by_confidence=learning.scale_by_confidence)


def save_model(path: str | Path, config: Config, model: TraversabilityModel, steps: int, source: str) -> None:
    """Write the model file `wvn predict` loads. `source` names what it learned from (a recording's path,
    a live source's name)."""
    checkpoint.save_atomic({
        "config": config.model_dump(),
        "model": {"dim": model.dim, "state_dict": model.state_dict()},
        "steps": steps,
        "recording": source,
    }, Path(path), KIND, version=VERSION)


def load_model(path: str | Path) -> tuple[Config, TraversabilityModel, dict[str, Any]]:
    """The config, the model (in eval mode) and the whole payload of a model file."""
    from ..plugin.registry import get_registry

    payload = checkpoint.load(Path(path), KIND, versions=READS)
    try:
        # the observers watched the training: a model is used where they may not be installed
        watched = {key: value for key, value in payload["config"].items() if key != "observers"}
        config = validate(watched, f"config saved in {path}", get_registry())
        saved = payload["model"]
        dim = saved["dim"] if payload["version"] >= 2 else saved["describe"]["dim"]
        model = build_model(dim, config.learning)
        model.load_state_dict(saved["state_dict"])
    except (KeyError, TypeError, ValueError, IndexError, AttributeError, RuntimeError) as exc:
        raise CheckpointError(f"model '{path}' does not hold a complete model of this wvn version "
                              f"({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
                              "expected a model.pt written by `wvn run`") from None
    return config, model.eval(), payload
