"""Sweeps and fleets on Ray (issue 9): many training + evaluation jobs from one sweep file.

| module | what it holds |
|---|---|
| ``spec.py`` | the sweep file (grid × list), job resolution, stable job ids |
| ``job.py`` | one job on a worker: station preparation (fleet), environments, train, evaluate |
| ``runner.py`` | Ray tasks, bounded retries, skip-if-done, failures, progress |
| ``tables.py`` | results table, quartiles across seeds, trade-off points, fleet summary |
| ``plots.py`` | the trade-off (Pareto) figure |
| ``commands.py`` | ``wetwell sweep`` |
"""

from wetwell.sweep.plots import pareto_figure
from wetwell.sweep.runner import SweepOutcome, run_sweep
from wetwell.sweep.spec import Job, SweepSpec, expand, load_sweep
from wetwell.sweep.tables import sweep_tables

__all__ = [
    "Job",
    "SweepOutcome",
    "SweepSpec",
    "expand",
    "load_sweep",
    "pareto_figure",
    "run_sweep",
    "sweep_tables",
]
