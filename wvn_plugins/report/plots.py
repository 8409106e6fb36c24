"""Pictures: traversability overlays (blue traversable, red untraversable, as in the paper)
and learning curves."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import matplotlib

matplotlib.use("Agg")  # files only; never needs a screen
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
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


# Ground truth as the overlays show it: the label values of docs/recordings.md and their colours.
LABEL_KEY = (("traversable (255)", (49, 54, 149)), ("untraversable (0)", (192, 26, 38)), ("ignored (other)", (150, 150, 150)))


def colorize_label(label: np.ndarray) -> np.ndarray:
    """H x W uint8 label -> H x W x 3 uint8: blue traversable (255), red untraversable (0), grey ignored."""
    out = np.empty((*label.shape, 3), np.uint8)
    out[:] = LABEL_KEY[2][1]
    out[label == 255] = LABEL_KEY[0][1]
    out[label == 0] = LABEL_KEY[1][1]
    return out


def overlay_figure(image: np.ndarray, traversability: np.ndarray, confidence: np.ndarray, threshold: float,
                   title: str = "", label: np.ndarray | None = None) -> Figure:
    """The image; traversability over it with a colour bar marking the threshold; confidence with its colour
    bar; and, with a label, the ground truth with its key."""
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize
    from matplotlib.patches import Patch

    n = 3 + (label is not None)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3.6), layout="constrained")
    for ax in axes:
        ax.axis("off")
    axes[0].imshow(image)
    axes[0].set_title("image", fontsize=8)
    axes[1].imshow(overlay(image, traversability, threshold))
    axes[1].set_title("traversability", fontsize=8)
    clipped = float(np.clip(threshold, 1e-3, 1 - 1e-3))
    bar = fig.colorbar(ScalarMappable(TwoSlopeNorm(vmin=0.0, vcenter=clipped, vmax=1.0), TRAV_CMAP), ax=axes[1],
                       orientation="horizontal", fraction=0.06, pad=0.04)
    bar.set_ticks([0.0, clipped, 1.0], labels=["0", f"threshold {threshold:.2f}", "1"], fontsize=7)
    bar.ax.axvline(clipped, color="k", lw=1.2)
    axes[2].imshow(confidence, cmap="viridis", vmin=0, vmax=1)
    axes[2].set_title("confidence", fontsize=8)
    bar = fig.colorbar(ScalarMappable(Normalize(0.0, 1.0), "viridis"), ax=axes[2], orientation="horizontal",
                       fraction=0.06, pad=0.04)
    bar.set_ticks([0.0, 0.5, 1.0], labels=["0 (novel)", "0.5", "1 (familiar)"], fontsize=7)
    if label is not None:
        axes[3].imshow(colorize_label(label))
        axes[3].set_title("ground truth", fontsize=8)
        axes[3].legend(handles=[Patch(color=(rgb[0] / 255, rgb[1] / 255, rgb[2] / 255), label=name) for name, rgb in LABEL_KEY],
                       loc="upper center", bbox_to_anchor=(0.5, -0.02), fontsize=7, ncol=1, frameon=False)
    if title:
        fig.suptitle(title, fontsize=9)
    return fig


OVERLAY_DPI = 110


def save_overlay(path: Path, image: np.ndarray, traversability: np.ndarray, confidence: np.ndarray,
                 threshold: float, title: str = "", label: np.ndarray | None = None) -> None:
    fig = overlay_figure(image, traversability, confidence, threshold, title, label)
    fig.savefig(path, dpi=OVERLAY_DPI)
    plt.close(fig)


class OverlayWriter:
    """Overlays of one threshold, many images: the picture of `save_overlay` at about a seventh of its cost.

    The figure (axes, colour bars, key) is laid out and drawn once per image size; each image then only
    redraws its four pictures and its title over that background (matplotlib's blitting) and is encoded
    by OpenCV. docs/outputs.md has the measurement.
    """

    def __init__(self, threshold: float, keep: int = 4):
        self.threshold = threshold
        self.keep = keep  # figures kept, one per (image size, with label or not)
        self._figures: dict[tuple, tuple[Figure, Any, list, Any]] = {}

    def write(self, path: Path, image: np.ndarray, traversability: np.ndarray, confidence: np.ndarray,
              title: str = "", label: np.ndarray | None = None) -> None:
        import cv2

        fig, background, pictures, suptitle = self._figure(image.shape[:2], label is not None)
        cast(FigureCanvasAgg, fig.canvas).restore_region(background)
        data = [image, overlay(image, traversability, self.threshold), confidence]
        if label is not None:
            data.append(colorize_label(label))
        for picture, values in zip(pictures, data):
            picture.set_data(values)
            picture.axes.draw_artist(picture)
        suptitle.set_text(title)
        fig.draw_artist(suptitle)
        rgba = np.asarray(cast(FigureCanvasAgg, fig.canvas).buffer_rgba())
        if not cv2.imwrite(str(path), cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR)):
            raise OSError(f"cannot write '{path}'")

    def close(self) -> None:
        for fig, *_ in self._figures.values():
            plt.close(fig)
        self._figures.clear()

    def _figure(self, shape: tuple[int, int], labelled: bool):
        key = (shape, labelled)
        if key not in self._figures:
            if len(self._figures) >= self.keep:
                plt.close(self._figures.pop(next(iter(self._figures)))[0])
            blank = np.zeros(shape, np.float32)
            fig = overlay_figure(np.zeros((*shape, 3), np.uint8), blank, blank, self.threshold, title="placeholder",
                                 label=np.zeros(shape, np.uint8) if labelled else None)
            fig.set_dpi(OVERLAY_DPI)
            fig.canvas.draw()  # the layout, with room for a title
            fig.set_layout_engine("none")
            pictures = [ax.get_images()[0] for ax in fig.axes if ax.get_images()]
            suptitle = next(t for t in fig.texts if t.get_text() == "placeholder")  # the title, fig.suptitle
            for artist in (*pictures, suptitle):
                artist.set_visible(False)
            fig.canvas.draw()
            background = cast(FigureCanvasAgg, fig.canvas).copy_from_bbox(fig.bbox)  # matplotlib.use("Agg") above
            for artist in (*pictures, suptitle):
                artist.set_visible(True)
            self._figures[key] = (fig, background, pictures, suptitle)
        return self._figures[key]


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
    if evaluation is not None:
        title = "against ground-truth labels"
    elif metrics.runtime == "live":
        title = "live does not score against labels (wvn run, wvn predict --labels do)"
    else:
        title = "no labels in this recording"
    ax.set(title=title, xlabel=xlabel)
    fig.tight_layout()
    return fig
