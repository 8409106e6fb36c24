"""The live runtime: a feature process (`feature.py`) and a learning process (`learning_process.py`)
exchanging typed messages (`messages.py`) in wall-clock time (docs/live.md)."""

from .feature import LiveError, LiveRun, RemoteTraceback, run_live

__all__ = ["LiveError", "LiveRun", "RemoteTraceback", "run_live"]
