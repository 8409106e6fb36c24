"""`wvn predict`: a trained model on a folder of images (docs/outputs.md).

The model file carries the config it was trained with, so the same backbone,
subsampler, inference mode and threshold are used. For every image ``<stem>.png|jpg``
it writes ``<stem>_trav.png`` and ``<stem>_conf.png`` (8-bit, input size, 0..255 for
0..1) and ``<stem>_trav_color.png`` (the overlays' colours: red below the threshold,
blue above). With a labels folder (same stems, the label values of docs/recordings.md)
it also scores the predictions: AUROC over all labelled pixels and accuracy at the
model's threshold.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from ..report import plots as report
from ..core.errors import RecordingError, WvnError
from ..report.evaluate import LabelScore
from ..learning.model_file import load_model
from ..pipeline.build import build_pipeline
from .run import claim_folder, release_folder

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
PREDICTIONS = "predictions.json"


def predict_folder(model_path: str | Path, images: str | Path, out: str | Path, labels: str | Path | None = None,
                   overlays: bool = False, progress: bool = True, overwrite: bool = False) -> dict:
    """Predict every image of `images` into `out`, a new or empty folder (`overwrite`: an earlier prediction's
    folder is replaced)."""
    images, out = Path(images), Path(out)
    files = sorted(p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES) if images.is_dir() else []
    if not files:
        raise RecordingError(f"--images '{images}' holds no PNG or JPEG images; expected a folder of <stem>.png/.jpg")
    config, model, payload = load_model(model_path)
    created = claim_folder(out, overwrite=overwrite, markers=(PREDICTIONS, "*_trav.png"))
    try:
        pipeline = build_pipeline(config)
    except BaseException:
        release_folder(out, created)  # a prediction that cannot start leaves no empty folder behind
        raise
    try:
        pipeline.check_feature_size(model.dim, f"model '{model_path}'")
    except BaseException:
        pipeline.close()
        release_folder(out, created)
        raise
    model = model.to(pipeline.device)
    threshold = float(model.threshold)
    score = LabelScore()
    writer = report.OverlayWriter(threshold) if overlays else None  # one layout for all: docs/outputs.md
    failed, started = [], time.monotonic()
    try:
        for file in tqdm(files, desc="predict", unit="image", disable=not progress, leave=False):
            image = cv2.imread(str(file), cv2.IMREAD_COLOR)
            if image is None:
                failed.append(f"{file}: does not decode as an image")
                continue
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
            try:
                extraction = pipeline.extractor(image, str(file))
                prediction = pipeline.predict(model, extraction, image.shape[:2])
            except WvnError as exc:
                failed.append(str(exc))
                continue
            _write_png(out / f"{file.stem}_trav.png", prediction.traversability)
            _write_png(out / f"{file.stem}_conf.png", prediction.confidence)
            _write_rgb(out / f"{file.stem}_trav_color.png", report.colorize(prediction.traversability, threshold))
            label = _label(Path(labels), file.stem, image.shape[:2]) if labels else None
            if label is not None:
                score.add(prediction.traversability, label)
            if writer is not None:
                writer.write(out / f"{file.stem}_overlay.png", image, prediction.traversability,
                             prediction.confidence, title=file.name, label=label)
    finally:
        pipeline.close()
        if writer is not None:
            writer.close()
    done = len(files) - len(failed)
    elapsed = time.monotonic() - started
    result = {
        "model": str(model_path), "images": done, "failed": failed, "threshold": threshold,
        "frames_per_s": done / elapsed if elapsed > 0 else None,
        "auroc": score.auroc() if labels else None,
        "accuracy": score.accuracy(threshold) if labels else None,
        "labelled_pixels": score.pixels,
    }
    (out / PREDICTIONS).write_text(json.dumps(result, indent=1))
    if done == 0:
        raise RecordingError(f"no image in '{images}' could be predicted; first problem: {failed[0]}")
    return result


def _write_png(path: Path, values: np.ndarray) -> None:
    if not cv2.imwrite(str(path), np.clip(np.rint(values * 255), 0, 255).astype(np.uint8)):
        raise WvnError(f"cannot write '{path}'")


def _write_rgb(path: Path, rgb: np.ndarray) -> None:
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise WvnError(f"cannot write '{path}'")


def _label(folder: Path, stem: str, shape: tuple[int, int]) -> np.ndarray | None:
    path = folder / f"{stem}.png"
    if not path.is_file():
        return None
    label = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if label is None or label.dtype != np.uint8 or label.shape != shape:
        raise RecordingError(f"label '{path}' is not an 8-bit single-channel PNG of {shape[1]}x{shape[0]} "
                             "like its image")
    return label


__all__ = ["IMAGE_SUFFIXES", "load_model", "predict_folder"]  # load_model: where wvn 0.1.0 had it
