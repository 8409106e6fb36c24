"""`wvn demo`: the whole method on the embedded default, no download, in a minute or two.

1. `wvn sim`: a simulated demonstration drive over gravel, grass, tall grass and once
   across mud, with labelled views from poses the drive never had (heldout/);
2. `wvn run offline`: the replay learns online from the drive's own traction;
3. `wvn predict`: the final model on the held-out views, scored against their labels.

The table is read back from the files the steps wrote (run/metrics.json,
heldout/predictions.json and the held-out class maps), so it says what they say.
Everything goes into one folder (default ./demo-output); a later demo replaces it.
"""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import InputError
from ..core.files import METRICS, MODEL
from ..report.metrics import read_metrics

OUT = Path("demo-output")
PRESET = "offline"
MARKER = "demo.json"  # written first and, with the results, last: a folder holding it may be replaced


def heldout_by_class(predictions: Path, heldout: Path) -> dict[int, np.ndarray]:
    """Predicted traversability (0..1, from each `<stem>_trav.png`) of the held-out pixels, by class id."""
    values: dict[int, list[np.ndarray]] = {}
    for path in sorted((Path(heldout) / "classes").glob("*.png")):
        cls = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if cls is None:
            raise InputError(f"{path} does not decode; expected a class map (8-bit PNG of class ids) as `wvn sim` writes")
        trav = cv2.imread(str(Path(predictions) / f"{path.stem}_trav.png"), cv2.IMREAD_UNCHANGED)
        if trav is None:
            continue  # an image predict could not use
        for c in np.unique(cls):
            values.setdefault(int(c), []).append(trav[cls == c] / 255.0)
    return {c: np.concatenate(v) for c, v in values.items()}


def run_demo(out: str | Path = OUT, *, seed: int = 0, duration: float = 60.0, progress: bool = True,
             echo=print) -> dict:
    """Simulate, learn, predict; returns `results(out)` and writes it to out/demo.json."""
    from ..config import load_config
    from .predict import predict_folder
    from .replay import run_replay
    from ..data.sim import simulate

    out = Path(out)
    _clear(out)
    began = time.monotonic()
    echo(f"[1/3] simulating a {duration:g} s demonstration (seed {seed}) into {out / 'recording'}")
    recording = simulate(out / "recording", seed=seed, duration=duration)
    echo(f"[2/3] learning online on its replay with the '{PRESET}' preset")
    run_replay(load_config(PRESET), recording, out / "run", progress=progress)
    echo("[3/3] predicting the held-out views, which the demonstration never saw")
    predict_folder(out / "run" / MODEL, recording / "heldout/images", out / "heldout",
                   labels=recording / "heldout/labels", overlays=True, progress=progress)
    result = {**results(out), "seed": seed, "duration": duration, "wall_s": time.monotonic() - began,
              "finished": True}
    (out / MARKER).write_text(json.dumps(result, indent=1))
    return result


def results(out: str | Path) -> dict:
    """The demo's numbers, from the files its steps wrote into `out`."""
    from ..data.sim import MUD

    out = Path(out)
    metrics = read_metrics(out / "run" / METRICS)
    predicted = json.loads((out / "heldout/predictions.json").read_text())
    mud = heldout_by_class(out / "heldout", out / "recording/heldout").get(MUD, np.zeros(0))
    return {
        "auroc": predicted["auroc"],
        "accuracy": predicted["accuracy"],
        "threshold": predicted["threshold"],
        "heldout_images": predicted["images"],
        "mud_below_threshold": float(np.mean(mud < predicted["threshold"])) if mud.size else None,
        "frames": metrics.frames.processed if metrics.frames else 0,
        "frames_per_s": metrics.throughput.frames_per_s,
        "training_steps": metrics.training.steps,
        "mission_nodes": metrics.mission.nodes,
        "valid_nodes": metrics.mission.valid_nodes,
    }


def table(result: dict, out: str | Path) -> str:
    """The printed summary: the numbers, then where the pictures and predictions are."""
    out = Path(out)
    mud = result["mud_below_threshold"]
    rows = [
        (f"AUROC on {result['heldout_images']} held-out views", f"{result['auroc']:.3f}"),
        (f"accuracy at the self-chosen threshold ({result['threshold']:.3f})", f"{result['accuracy']:.3f}"),
        ("held-out mud pixels below the threshold", "-" if mud is None else f"{mud:.0%}"),
        ("replay speed", f"{result['frames_per_s']:.1f} frames/s ({result['frames']} frames)"),
        ("training steps", f"{result['training_steps']}"),
        ("mission nodes", f"{result['mission_nodes']} ({result['valid_nodes']} with labels)"),
    ]
    width = max(len(name) for name, _ in rows)
    lines = [f"  {name:<{width}}  {value}" for name, value in rows]
    lines += [
        "",
        f"  overlays (held-out):   {out / 'heldout'}/*_overlay.png",
        f"  overlays (replay):     {out / 'run/overlays'}/",
        f"  learning curves:       {out / 'run/learning_curves.png'}",
        f"  predictions:           {out / 'heldout'}/*_trav.png, *_conf.png",
        f"  model, metrics:        {out / 'run' / MODEL}, {out / 'run' / METRICS}",
    ]
    return "\n".join(lines)


def _clear(out: Path) -> None:
    """Make `out` an empty folder: it may be new, empty, or an earlier demo's."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out '{out}' is a file; expected a folder for the demo's outputs")
    if out.is_dir() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise InputError(f"--out '{out}' holds files that are not a demo's; choose an empty or new folder")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / MARKER).write_text(json.dumps({"finished": False}))
