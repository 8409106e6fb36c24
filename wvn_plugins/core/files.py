"""The files of a run's output folder (docs/outputs.md), named once."""

MODEL = "model.pt"  # what `wvn run` and `wvn live` write and `wvn predict` loads
CHECKPOINT = "checkpoint.pt"  # `wvn run --resume` continues from it
METRICS = "metrics.json"  # docs/metrics.md
CURVES = "learning_curves.png"
OVERLAYS = "overlays"
