"""Sweeps and fleets on Ray (issue 9): many training + evaluation jobs from one sweep file.

| module | what it holds |
|---|---|
| ``spec.py`` | the sweep file (grid × list), job resolution, stable job ids |
| ``job.py`` | one job on a worker: station preparation (fleet), environments, train, evaluate |
| ``inputs.py`` | other forms of the forecast inputs (``env_options.forecast_inputs``), for experiments |
| ``runner.py`` | Ray tasks, bounded retries, skip-if-done, failures, progress |
| ``tables.py`` | results table, quartiles across seeds, trade-off points, fleet summary |
| ``plots.py`` | the trade-off (Pareto) figure |
| ``commands.py`` | ``wetwell sweep`` |

The names below are imported on first use, so ``wetwell --help`` does not pay for pandas or Ray.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Job": "wetwell.sweep.spec",
    "SweepSpec": "wetwell.sweep.spec",
    "expand": "wetwell.sweep.spec",
    "load_sweep": "wetwell.sweep.spec",
    "SweepOutcome": "wetwell.sweep.runner",
    "run_sweep": "wetwell.sweep.runner",
    "pareto_figure": "wetwell.sweep.plots",
    "sweep_tables": "wetwell.sweep.tables",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'wetwell.sweep' has no attribute {name!r}")
