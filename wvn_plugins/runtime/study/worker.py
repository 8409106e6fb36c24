"""One cell of a study, run in a process of its own by whichever backend runs the study.

`run_cell(folder, threads)` reads the cell's identity from its folder (cell.json), runs
its replay (continuing from its checkpoint where there is one: `resume_replay`, bit for
bit the uninterrupted run), then predicts its held-out views; it returns the exit status.
A job of the study's feature pre-pass goes to `prepass.run_prepass` instead.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from ...core.files import CHECKPOINT, MODEL
from .cells import CELL, HELDOUT, HELDOUT_RESULT, LOG, finished_metrics


def warm_up() -> None:
    """Import what a cell needs (torch, OpenCV, the plugins' entry points, the replay and predict) ahead
    of the first cell; a process that will run cells (a pool worker, a Ray task) calls it while it waits
    for one. Best effort: a failure here is met again by the first cell, in its own log."""
    try:
        import cv2  # noqa: F401
        import torch  # noqa: F401

        from ...plugin.registry import get_registry
        from .. import predict, replay  # noqa: F401

        get_registry()
    except Exception:  # noqa: BLE001
        pass


def run_cell(folder: Path, threads: int, recording: str | None = None) -> int:
    """0 when done; 130 when the replay was interrupted (the next invocation resumes it). `recording`: the
    cell's recording on this machine, where not at the path its cell.json names (shipped with a Ray task)."""
    import cv2
    import torch

    torch.set_num_threads(threads)  # a config's runtime.threads, if set, still wins
    cv2.setNumThreads(threads)
    from ...config import validate
    from ...core.errors import CheckpointError
    from ...core.cache import FeatureCache
    from ...plugin.registry import get_registry
    from ..predict import predict_folder
    from ..replay import resume_replay, run_replay

    cell = json.loads((folder / CELL).read_text())
    cache = cell.get("feature_cache")
    feature_cache = FeatureCache(cache["folder"], cache["limit"]) if cache else None
    # The replay's progress bar goes into the cell's log (stderr is the log here), a line every 10 s: the
    # study's status lines show its last one. tqdm reads TQDM_* variables as its defaults.
    os.environ["TQDM_MININTERVAL"] = "10"
    if "prepass" in cell:  # not a cell: a share of the study's features, into its cache
        from .prepass import run_prepass

        return run_prepass(folder, {**cell["prepass"], "recording": recording or cell["prepass"]["recording"]},
                           feature_cache)
    if finished_metrics(folder) is None:
        metrics = None
        if (folder / CHECKPOINT).is_file():
            try:
                metrics = resume_replay(folder, progress=True, feature_cache=feature_cache, recording=recording)
            except CheckpointError as exc:
                print(f"cannot resume ({exc}); starting afresh")
        if metrics is None:
            config = validate(cell["config"], str(folder / CELL), get_registry())
            metrics = run_replay(config, recording or cell["recording"], folder, progress=True, overwrite=True,
                                 keep=(CELL, LOG, HELDOUT, HELDOUT_RESULT), feature_cache=feature_cache)
        if not metrics["finished"]:
            print("interrupted; the next invocation resumes from the checkpoint")
            return 130
    if cell["heldout"]:
        heldout = Path(cell["heldout"])
        result = predict_folder(folder / MODEL, heldout / "images", folder / HELDOUT, labels=heldout / "labels",
                                progress=False, overwrite=True)
        keep = {k: result[k] for k in ("images", "auroc", "accuracy", "labelled_pixels")}
        (folder / HELDOUT_RESULT).write_text(json.dumps({"heldout": cell["heldout"], **keep}, indent=1))
        print(f"held-out: {result['images']} images, AUROC {result['auroc']}, accuracy {result['accuracy']}")
    return 0
