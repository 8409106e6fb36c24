"""Layer 1, reporting: scores against labels, pictures.

Imports only the core (docs/architecture.md).
"""

from typing import Any

# The names of the module wvn_plugins.report 0.1.0, now report/plots.py; imported on first use,
# since matplotlib is what the live learning process never loads.
_PLOTS = ("TRAV_CMAP", "colorize", "overlay", "save_overlay", "save_learning_curves")


def __getattr__(name: str) -> Any:
    if name in _PLOTS:
        from . import plots

        return getattr(plots, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
