"""The figures every scenario is scored by (issue 7), as pure functions of trajectories.

An episode's record is its level at every step, ``level_m[0]`` being the recorded initial
level (the same for every scenario), then one end-of-step level per control step — so a
simulated scenario and the recorded history have the same number of records.

| figure | unit | definition |
|---|---|---|
| ``alarm_records`` | records | levels above ``levels.alarm_m`` |
| ``alarm_events`` | events | entries above ``levels.alarm_m`` (an episode that starts above counts one) |
| ``unavoidable_alarms`` | events | episodes that start above ``levels.alarm_m`` |
| ``overflow_records`` | records | levels at or above ``levels.overflow_m`` |
| ``overflow_m3`` | m³ | spilled volume (``None`` where the model does not estimate it) |
| ``energy_mwh`` | MWh | pump energy |
| ``kwh_per_m3`` | kWh/m³ | energy per pumped volume |
| ``level_mean_m``, ``level_std_m`` | m | over all records |
| ``starts_per_day`` | 1/day | pump starts per day of operation |
| ``saving_captured`` | – | (rules − this) / (rules − optimum) on energy, same model |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]

FIGURES = (
    "alarm_records",
    "alarm_events",
    "unavoidable_alarms",
    "overflow_records",
    "overflow_m3",
    "energy_mwh",
    "kwh_per_m3",
    "level_mean_m",
    "level_std_m",
    "starts_per_day",
    "saving_captured",
)


@dataclass(frozen=True)
class EpisodeResult:
    """One episode of one scenario: ``level_m`` (N,) records, the rest per step (N − 1,)."""

    level_m: FloatArray
    energy_kwh: FloatArray
    outflow_m3h: FloatArray
    power_kw: FloatArray  # (N − 1, n_pumps)
    overflow_m3: FloatArray | None


def alarm_events(level_m: npt.ArrayLike, alarm_m: float) -> int:
    """Entries above ``alarm_m``: rising crossings, plus one if the record starts above."""
    above = np.asarray(level_m) > alarm_m
    if above.size == 0:
        return 0
    return int(above[0]) + int(np.count_nonzero(above[1:] & ~above[:-1]))


def pump_starts(power_kw: npt.ArrayLike) -> int:
    """Pump starts: a pump that draws power at a step and did not at the step before."""
    running = np.asarray(power_kw) > 0
    if running.shape[0] < 2:
        return 0
    return int(np.count_nonzero(running[1:] & ~running[:-1]))


def figures(station: Station, episodes: Sequence[EpisodeResult]) -> dict[str, float | int | None]:
    """The scenario's figures over all its episodes (``saving_captured`` is filled in later)."""
    lv = station.levels
    dt_h = station.step_s / 3600.0
    levels = np.concatenate([e.level_m for e in episodes])
    energy_kwh = float(sum(e.energy_kwh.sum() for e in episodes))
    pumped_m3 = float(sum(e.outflow_m3h.sum() for e in episodes)) * dt_h
    steps = sum(e.energy_kwh.size for e in episodes)
    spilled = (
        None
        if any(e.overflow_m3 is None for e in episodes)
        else float(sum(e.overflow_m3.sum() for e in episodes if e.overflow_m3 is not None))
    )
    return {
        "alarm_records": int(np.count_nonzero(levels > lv.alarm_m)),
        "alarm_events": sum(alarm_events(e.level_m, lv.alarm_m) for e in episodes),
        "unavoidable_alarms": sum(int(e.level_m[0] > lv.alarm_m) for e in episodes),
        "overflow_records": int(np.count_nonzero(levels >= lv.overflow_m - 1e-9)),
        "overflow_m3": spilled,
        "energy_mwh": energy_kwh / 1000.0,
        "kwh_per_m3": energy_kwh / pumped_m3 if pumped_m3 > 0 else None,
        "level_mean_m": float(levels.mean()),
        "level_std_m": float(levels.std()),
        "starts_per_day": sum(pump_starts(e.power_kw) for e in episodes) / max(steps * dt_h / 24.0, 1e-9),
        "saving_captured": None,
    }


def saving_captured(energy_mwh: float, rules_mwh: float, optimum_mwh: float) -> float | None:
    """Share of the achievable saving a controller captures: (rules − it) / (rules − optimum)."""
    gap = rules_mwh - optimum_mwh
    if gap <= 0:
        return None
    return (rules_mwh - energy_mwh) / gap


def quartiles(values: npt.ArrayLike) -> dict[str, float]:
    """q25 / q50 / q75 of a sample (the paper reports its agents this way)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"q25": float("nan"), "q50": float("nan"), "q75": float("nan"), "n": 0}
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return {"q25": float(q25), "q50": float(q50), "q75": float(q75), "n": int(v.size)}
