"""The evaluation stage as one function: test episodes → scenarios → report."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from wetwell.config import Station, load_station
from wetwell.control.mpc import Uncertainty
from wetwell.control.safety import SafetyLimits
from wetwell.emulator.episodes import FORECASTS_FILE
from wetwell.emulator.model import load_emulator
from wetwell.evaluate.report import write_report
from wetwell.evaluate.scenarios import (
    MPC_VARIANTS,
    MpcSettings,
    find_policy_runs,
    load_test_episodes,
    run_scenarios,
    start_cost_kwh,
)


def evaluate(
    data_dir: str | Path,
    emulator_dir: str | Path,
    run_dirs: Sequence[str | Path],
    out_dir: str | Path,
    station: Station | str | Path | None = None,
    progress: Callable[[str], None] | None = None,
    sweep_dir: str | Path | None = None,
    tags: str | Path | None = None,
    mpc: bool = True,
    mpc_uncertainty: Uncertainty = "upper",
    mpc_replan_every: int = 1,
) -> dict[str, Any]:
    """Run every scenario on the test episodes of ``data_dir``; write ``out_dir``; return evaluation.json.

    ``station``: the plant's physics (a station file or object); by default the station the
    emulator was fitted for. ``sweep_dir``: a reward sweep whose trade-off joins the report.
    ``tags``: the service's tag map whose ``safety:`` limits the supervised agents run under
    (default: the built-in one, ``stations/default.tags.yaml``). ``mpc``: add the MPC scenarios
    (planning on the emulator; ``mpc_uncertainty`` for the probabilistic forecasts, a start
    priced as the agents' reward prices it, a plan every ``mpc_replan_every`` steps).
    """
    emulator = load_emulator(emulator_dir)
    st = (
        emulator.station
        if station is None
        else station
        if isinstance(station, Station)
        else load_station(station)
    )
    limits, tags_path = deployed_limits(st, tags)
    runs = find_policy_runs(run_dirs)
    settings = None
    if mpc:
        have_forecasts = (Path(data_dir) / FORECASTS_FILE).is_file()
        settings = MpcSettings(
            mpc_uncertainty,
            start_cost_kwh(st, runs),
            mpc_replan_every,
            MPC_VARIANTS if have_forecasts else tuple(v for v in MPC_VARIANTS if v != "probabilistic"),
            None
            if have_forecasts
            else f"mpc_probabilistic: no {FORECASTS_FILE} in {data_dir}; run `wetwell forecast fit` first",
        )
        if settings.skipped and progress is not None:
            progress(settings.skipped)
    variants = set(runs) | (set(settings.variants) if settings is not None else set())
    episodes = load_test_episodes(data_dir, st, variants)
    done = run_scenarios(st, emulator, episodes, runs, progress, limits, settings)
    safety = {"tags": tags_path, "limits": limits.model_dump()}
    return write_report(
        out_dir,
        st,
        episodes,
        done.results,
        {v: r.run_dir for v, r in runs.items()},
        done.discretisation_kwh,
        sweep_dir,
        safety,
        None if settings is None else settings.to_dict(),
        done.solve_cpu_s,
        done.outside_envelope,
        _fitness(emulator_dir),
    )


def _fitness(emulator_dir: str | Path) -> dict[str, Any] | None:
    """``emulator.json → fitness`` (None for an emulator fitted before the checks existed)."""
    import json

    path = Path(emulator_dir) / "emulator.json"
    try:
        return json.loads(path.read_text()).get("fitness") if path.is_file() else None
    except (OSError, ValueError):
        return None


def deployed_limits(station: Station, tags: str | Path | None = None) -> tuple[SafetyLimits, str]:
    """The supervisor's limits as the service reads them (``wetwell.service.tags.load_tagmap``).

    A tag map given is checked against ``station`` in full, as ``wetwell control run`` does;
    the built-in one (written for the default station's pumps) lends only its ``safety:``
    block, with the guard placed below the station's own alarm level, checked against its levels.
    """
    from wetwell.service.tags import default_tagmap_path, load_tagmap

    if tags is not None:
        return load_tagmap(tags, station).safety, str(tags)
    path = default_tagmap_path()
    # its guard level is the default station's (7.0 m); for any station the guard sits the
    # same distance below that station's own alarm level
    default = load_tagmap(path).safety
    limits = default.model_copy(update={"guard_level_m": None})
    limits.check_against(station)
    return limits, str(path)
