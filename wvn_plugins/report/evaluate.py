"""Scoring predictions against ground-truth label images (docs/recordings.md).

Label pixels: 255 traversable, 0 untraversable, anything else ignored. AUROC is over
pixels (the threshold-free quality of the traversability image); accuracy uses the
model's own self-chosen threshold, as a planner would.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
from sklearn.metrics import roc_auc_score

TRAVERSABLE, UNTRAVERSABLE = 255, 0


@dataclass
class LabelScore:
    """Pixels of one or many frames, pooled; `step` keeps every step-th pixel per axis."""

    step: int = 2
    scores: list[np.ndarray] = field(default_factory=list)
    truths: list[np.ndarray] = field(default_factory=list)

    def add(self, traversability: np.ndarray, label: np.ndarray) -> None:
        if traversability.shape != label.shape:
            raise ValueError(f"prediction {traversability.shape} and label {label.shape} differ in size")
        s = traversability[:: self.step, :: self.step].ravel()
        y = label[:: self.step, :: self.step].ravel()
        keep = (y == TRAVERSABLE) | (y == UNTRAVERSABLE)
        self.scores.append(s[keep].astype(np.float32))
        self.truths.append(y[keep] == TRAVERSABLE)

    @property
    def pixels(self) -> int:
        return int(sum(len(s) for s in self.scores))

    def auroc(self) -> float | None:
        """None when the labels hold one class only (AUROC is undefined then)."""
        if not self.scores:
            return None
        y = np.concatenate(self.truths)
        if y.all() or not y.any():
            return None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return float(roc_auc_score(y, np.concatenate(self.scores)))

    def accuracy(self, threshold: float) -> float | None:
        if not self.pixels:
            return None
        s, y = np.concatenate(self.scores), np.concatenate(self.truths)
        return float(np.mean((s >= threshold) == y))


def score_frame(traversability: np.ndarray, label: np.ndarray, threshold: float) -> dict:
    one = LabelScore()
    one.add(traversability, label)
    return {"auroc": one.auroc(), "accuracy": one.accuracy(threshold), "pixels": one.pixels}
