"""An observer: every training step's losses and threshold, written as training_steps.csv into the run's folder.

Observer hooks are module functions; they run in the process that runs the pipeline (in `wvn
live`, the feature process, which the learning process forwards its steps to).
"""

import csv
from pathlib import Path

from wvn_plugins import LOSS_KEYS, FrameEvent, RunSummary, TrainingStepEvent, hookimpl

FILE = "training_steps.csv"
_steps: list[list[float]] = []  # one row per step until the run ends
_frames = {"processed": 0, "inferred": 0}


@hookimpl
def on_frame_processed(event: FrameEvent) -> None:
    _frames["processed"] += 1
    _frames["inferred"] += int(event.prediction is not None)


@hookimpl
def on_training_step(event: TrainingStepEvent) -> None:
    _steps.append([event.step, event.t, *(event.losses[key] for key in LOSS_KEYS), event.threshold])


@hookimpl
def on_run_finished(summary: RunSummary) -> None:
    if summary.out_dir is not None:
        with open(Path(summary.out_dir) / FILE, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["step", "t", *(f"loss_{key}" for key in LOSS_KEYS), "threshold"])
            writer.writerows(_steps)
        print(f"wvn-example-plugins: {len(_steps)} training steps and {_frames['processed']} frames "
              f"({_frames['inferred']} inferred) observed; {FILE} written")
    _steps.clear()
    _frames.update(processed=0, inferred=0)
