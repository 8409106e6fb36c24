"""`wvn study STUDY.yaml`: a grid of configs x seeds x recordings, one replay per cell (docs/studies.md).

- `spec`: the STUDY.yaml, everything checked before any cell runs (`load_study`);
- `cells`: a cell and what its folder holds; the `Backend` protocol that runs cells;
- `worker`: one cell, in a process of its own (`run_cell`);
- `prepass`: the feature pre-pass, the features of every frame into the study's cache before the cells;
- `pool`: the process backend (`ProcessPool`), workers on this machine;
- `driver`: `run_study`, which plans, runs the cells not done on a backend and writes the results
  (the tables and the picture: `wvn_plugins.report.study`).

The names below are imported on first use, so that `pool` can be imported (and its workers started)
without torch.
"""

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # what the names are, for type checkers
    from ...report.study import ReportSpec, cell_values, save_loss_curves, smooth
    from .cells import CELL, HELDOUT, LOG, Backend, Cell, cell_state, finished_metrics, heldout_result
    from .driver import run_study, write_results
    from .pool import ProcessPool
    from .spec import NAME, SimSpec, Study, StudySpec, load_study, simulate_missing

_WHERE = {"ReportSpec": "...report.study", "cell_values": "...report.study", "save_loss_curves": "...report.study",
          "smooth": "...report.study", "run_study": ".driver", "write_results": ".driver", "ProcessPool": ".pool",
          **dict.fromkeys(["CELL", "HELDOUT", "LOG", "Backend", "Cell", "cell_state", "finished_metrics",
                           "heldout_result"], ".cells"),
          **dict.fromkeys(["NAME", "SimSpec", "Study", "StudySpec", "load_study", "simulate_missing"], ".spec")}

__all__ = ["CELL", "HELDOUT", "LOG", "NAME", "Backend", "Cell", "ProcessPool", "ReportSpec", "SimSpec", "Study",
           "StudySpec", "cell_state", "cell_values", "finished_metrics", "heldout_result", "load_study", "run_study",
           "save_loss_curves", "simulate_missing", "smooth", "write_results"]


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(import_module(_WHERE[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
