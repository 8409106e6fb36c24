"""Pictures: traversability overlays (blue traversable, red untraversable, as in the paper)
and learning curves."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; never needs a screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import LinearSegmentedColormap, TwoSlopeNorm  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from .metrics import RunMetrics  # noqa: E402

# The paper's colours: TraversableBlue (49, 54, 149) and UntraversableRed (192, 26, 38).
TRAV_CMAP = LinearSegmentedColormap.from_list(
    "wvn", [(192 / 255, 26 / 255, 38 / 255), (1.0, 1.0, 0.85), (49 / 255, 54 / 255, 149 / 255)]
)


def colorize(traversability: np.ndarray, threshold: float) -> np.ndarray:
    """H x W in [0, 1] -> H x W x 3 uint8: red below the threshold, blue above it."""
    threshold = float(np.clip(threshold, 1e-3, 1 - 1e-3))
    norm = TwoSlopeNorm(vmin=0.0, vcenter=threshold, vmax=1.0)
    return (TRAV_CMAP(norm(traversability))[..., :3] * 255).astype(np.uint8)


def overlay(image: np.ndarray, traversability: np.ndarray, threshold: float, alpha: float = 0.55) -> np.ndarray:
    colours = colorize(traversability, threshold).astype(np.float32)
    return (alpha * colours + (1 - alpha) * image.astype(np.float32)).astype(np.uint8)


def save_overlay(path: Path, image: np.ndarray, traversability: np.ndarray, confidence: np.ndarray,
                 threshold: float, title: str = "", label: np.ndarray | None = None) -> None:
    panels = [("image", image), (f"traversability (threshold {threshold:.2f})", overlay(image, traversability, threshold)),
              ("confidence", confidence)]
    if label is not None:
        panels.append(("ground truth", label))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.0))
    for ax, (name, picture) in zip(axes, panels):
        if picture.ndim == 2:
            ax.imshow(picture, cmap="gray" if name == "ground truth" else "viridis", vmin=0,
                      vmax=255 if picture.dtype == np.uint8 else 1)
        else:
            ax.imshow(picture)
        ax.set_title(name, fontsize=8)
        ax.axis("off")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def save_learning_curves(path: Path, metrics: RunMetrics) -> None:
    fig = learning_curves(metrics)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def learning_curves(metrics: RunMetrics) -> Figure:
    """Losses per component, the threshold, mission size and (with labels) AUROC over time since the start."""
    steps = metrics.training.model_dump()
    t0 = metrics.start()  # stamps of a converted bag are ~1.7e9: a person reads time since the start
    xlabel = "time since the recording's start [s]" if metrics.runtime == "replay" else \
        "time since the source's first stamp [s]"
    t = np.asarray(steps["t"]) - t0
    evaluation = metrics.evaluation if metrics.evaluation and metrics.evaluation.t else None  # None: no labels
    fig, axes = plt.subplots(2, 2, figsize=(10, 6.5))
    ax = axes[0, 0]
    for key, colour in (("loss_total", "k"), ("loss_trav", "tab:blue"), ("loss_reco", "tab:orange")):
        if len(steps.get(key, [])):
            ax.plot(t, steps[key], colour, lw=0.8, label=key.removeprefix("loss_"))
    ax.set(title="training loss", xlabel=xlabel, yscale="log")
    if len(t):
        ax.legend(fontsize=8)
    ax = axes[0, 1]
    if len(t):
        ax.plot(t, steps["threshold"], "tab:purple", lw=0.8)
    ax.set(title="traversability threshold (self-chosen)", xlabel=xlabel, ylim=(0, 1))
    ax = axes[1, 0]
    graph = metrics.mission.curve.model_dump()
    if graph.get("t"):
        ax.plot(np.asarray(graph["t"]) - t0, graph["nodes"], label="mission nodes")
        ax.plot(np.asarray(graph["t"]) - t0, graph["valid_nodes"], label="valid nodes")
        ax.legend(fontsize=8)
    ax.set(title="mission graph", xlabel=xlabel)
    ax = axes[1, 1]
    if evaluation is not None:
        ev = evaluation.model_dump()
        ax.plot(np.asarray(ev["t"]) - t0, ev["auroc"], ".-", ms=2, lw=0.8, label="AUROC")
        ax.plot(np.asarray(ev["t"]) - t0, ev["accuracy"], ".-", ms=2, lw=0.8, label="accuracy at threshold")
        ax.legend(fontsize=8)
        ax.set(ylim=(0, 1.02))
    ax.set(title="against ground-truth labels" if evaluation is not None else "no labels in this recording",
           xlabel=xlabel)
    fig.tight_layout()
    return fig
