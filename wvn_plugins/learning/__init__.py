"""Layer 3, online learning: supervision and mission graphs, the trainer, the learner.

Imports the core, the plugin contract and the config (docs/architecture.md).
"""

# the names of the module wvn_plugins.learning 0.1.0, now learning/trainer.py
from .trainer import (NEGATIVE_CONFIDENCE, NodeLike, StepResult, Trainer, reconstruction_loss, roc_segments,
                      roc_threshold, select_threshold, traversability_loss)

__all__ = ["NEGATIVE_CONFIDENCE", "NodeLike", "StepResult", "Trainer", "reconstruction_loss", "roc_segments",
           "roc_threshold", "select_threshold", "traversability_loss"]
