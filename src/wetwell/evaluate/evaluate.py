"""The evaluation stage as one function: test episodes → scenarios → report."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from wetwell.config import Station, load_station
from wetwell.emulator.model import load_emulator
from wetwell.evaluate.report import write_report
from wetwell.evaluate.scenarios import find_policy_runs, load_test_episodes, run_scenarios


def evaluate(
    data_dir: str | Path,
    emulator_dir: str | Path,
    run_dirs: Sequence[str | Path],
    out_dir: str | Path,
    station: Station | str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    sweep_dir: str | Path | None = None,
) -> dict[str, Any]:
    """Run every scenario on the test episodes of ``data_dir``; write ``out_dir``; return evaluation.json.

    ``station``: the plant's physics (a station file or object); by default the station the
    emulator was fitted for. ``sweep_dir``: a reward sweep whose trade-off joins the report.
    """
    emulator = load_emulator(emulator_dir)
    st = (
        emulator.station
        if station is None
        else station
        if isinstance(station, Station)
        else load_station(station)
    )
    runs = find_policy_runs(run_dirs)
    episodes = load_test_episodes(data_dir, st, runs.keys())
    results, disc = run_scenarios(st, emulator, episodes, runs, progress)
    return write_report(
        out_dir, st, episodes, results, {v: r.run_dir for v, r in runs.items()}, disc, sweep_dir
    )
