"""The live runtime: a feature process (`feature.py`) and a learning process (`learning_process.py`)
exchanging typed messages (`messages.py`) in wall-clock time (docs/live.md); the feature process
supervises the learning process through `supervisor.py`."""

from .feature import LiveRun, run_live
from .supervisor import LiveError, RemoteTraceback

__all__ = ["LiveError", "LiveRun", "RemoteTraceback", "run_live"]
