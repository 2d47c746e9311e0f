"""The figures every scenario is scored by (issue 7), as pure functions of trajectories.

An episode's record is its level at every step, ``level_m[0]`` being the recorded initial
level (the same for every scenario), then one end-of-step level per control step — so a
simulated scenario and the recorded history have the same number of records.

| figure | unit | definition |
|---|---|---|
| ``alarm_records`` | records | levels above ``levels.alarm_m`` (:func:`wetwell.alarm.above_alarm`) |
| ``alarm_events`` | events | entries above ``levels.alarm_m`` (an episode that starts above counts one) |
| ``unavoidable_alarms`` | events | episodes that start above ``levels.alarm_m`` |
| ``dry_records`` | records | levels below the band's low edge ``levels.band_low_m`` (:func:`wetwell.alarm.dry_running`) |
| ``dry_events`` | events | entries below ``levels.band_low_m`` |
| ``overflow_records`` | records | levels at or above ``levels.overflow_m`` |
| ``overflow_m3`` | m³ | spilled volume (``None`` where the model does not estimate it) |
| ``energy_mwh`` | MWh | pump energy |
| ``kwh_per_m3`` | kWh/m³ | energy per pumped volume |
| ``stored_change_m3`` | m³ | water left in the tank: Σ over episodes of V(last level) − V(first level) |
| ``energy_corrected_mwh`` | MWh | ``energy_mwh`` + ``stored_change_m3`` × ``kwh_per_m3``: what pumping the tank back to its initial level at the scenario's own kWh/m³ would add (less, when it ends lower) |
| ``level_mean_m``, ``level_std_m`` | m | over all records |
| ``starts_per_day`` | 1/day | pump starts per day of operation |
| ``fallback_steps`` | steps | steps the supervisor sent the fallback's command (``None`` without a supervisor) |
| ``takeovers_per_day`` | 1/day | entries into fallback per day (``None`` without a supervisor) |
| ``saving_captured`` | – | (rules − this) / (rules − optimum) on energy, same model |
| ``saving_captured_corrected`` | – | the same on ``energy_corrected_mwh`` |

Every energy comparison between scenarios is given raw and corrected for the water left in
the tank: scenarios start from the same recorded level but end at different ones.

Money and motors (:func:`money_figures`, keys ``MONEY_FIGURES``; ``None`` where the station
file has no tariff, no clean-out or no outflow limit, or the episode carries no prices):

| figure | unit | definition |
|---|---|---|
| ``cost`` | currency | Σ energy × the step's price (``EpisodeResult.price_per_kwh``), plus the demand charge on each local month's peak when the tariff has one and the episodes carry ``start_utc`` |
| ``cost_per_m3`` | currency/m³ | ``cost`` / pumped volume |
| ``starts_per_pump_day_mean``, ``…_max`` | 1/day | starts of each pump per day of operation: mean and worst pump |
| ``worst_hour_starts`` | starts | most starts of one pump within any 60 min (``control/limits.py``) |
| ``shortest_run_s``, ``shortest_rest_s`` | s | shortest complete run and rest (spells cut by an episode's ends left out) |
| ``run_hour_spread_h`` | h | within each pump type, most − fewest run hours; the largest over types |
| ``cleanouts_done`` | events | entries into the clean-out level (:func:`wetwell.alarm.cleaned`) |
| ``cleanouts_missed`` | periods | with ``window_h`` and the episodes' ``start_utc``: windows (one in every ⌊every_h / 24⌋) whole inside an episode with no record at the clean-out level (:class:`wetwell.control.cleanout.CleanoutSchedule`, the constrained optimum's schedule); otherwise, per episode, ⌊gap / every_h⌋ over the gaps between the start, each record at the clean-out level and the end |
| ``limit_violations`` | count | broken motor limits in the log, replayed by :func:`wetwell.control.limits.violations` |
| ``outflow_limit_steps`` | steps | steps whose outflow exceeds ``outflow_max_m3h`` |
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.alarm import above_alarm, cleaned, dry_running, events
from wetwell.config import Station
from wetwell.control.cleanout import CleanoutSchedule
from wetwell.control.limits import run_hours as pump_run_hours
from wetwell.control.limits import runs_and_rests, starts_log, violations, worst_window_starts
from wetwell.station.tank import TankGeometry
from wetwell.tariff import demand_charge

FloatArray = npt.NDArray[np.float64]

FIGURES = (
    "alarm_records",
    "alarm_events",
    "unavoidable_alarms",
    "dry_records",
    "dry_events",
    "overflow_records",
    "overflow_m3",
    "energy_mwh",
    "kwh_per_m3",
    "stored_change_m3",
    "energy_corrected_mwh",
    "level_mean_m",
    "level_std_m",
    "starts_per_day",
    "fallback_steps",
    "takeovers_per_day",
    "saving_captured",
    "saving_captured_corrected",
)

MONEY_FIGURES = (
    "cost",
    "cost_per_m3",
    "starts_per_pump_day_mean",
    "starts_per_pump_day_max",
    "worst_hour_starts",
    "shortest_run_s",
    "shortest_rest_s",
    "run_hour_spread_h",
    "cleanouts_done",
    "cleanouts_missed",
    "limit_violations",
    "outflow_limit_steps",
)


@dataclass(frozen=True)
class EpisodeResult:
    """One episode of one scenario: ``level_m`` (N,) records, the rest per step (N − 1,).

    ``fallback`` (N − 1,): True where the safety supervisor sent its fallback's command;
    ``None`` for a scenario that runs without a supervisor.
    """

    level_m: FloatArray
    energy_kwh: FloatArray
    outflow_m3h: FloatArray
    power_kw: FloatArray  # (N − 1, n_pumps)
    overflow_m3: FloatArray | None
    fallback: npt.NDArray[np.bool_] | None = None
    price_per_kwh: FloatArray | None = None  # (N − 1,) [currency/kWh], the tariff's step prices
    start_utc: pd.Timestamp | None = None  # start of the first step
    online: npt.NDArray[np.bool_] | None = None  # (N − 1, n_pumps)


def alarm_events(level_m: npt.ArrayLike, alarm_m: float) -> int:
    """Entries above ``alarm_m``: rising crossings, plus one if the record starts above."""
    return events(np.asarray(level_m) > alarm_m)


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
    tank = TankGeometry.from_station(station)
    levels = np.concatenate([e.level_m for e in episodes])
    energy_kwh = float(sum(e.energy_kwh.sum() for e in episodes))
    pumped_m3 = float(sum(e.outflow_m3h.sum() for e in episodes)) * dt_h
    steps = sum(e.energy_kwh.size for e in episodes)
    spilled = (
        None
        if any(e.overflow_m3 is None for e in episodes)
        else float(sum(e.overflow_m3.sum() for e in episodes if e.overflow_m3 is not None))
    )
    days = max(steps * dt_h / 24.0, 1e-9)
    kwh_per_m3 = energy_kwh / pumped_m3 if pumped_m3 > 0 else None
    stored_m3 = float(sum(float(tank.volume(e.level_m[-1]) - tank.volume(e.level_m[0])) for e in episodes))
    supervised = all(e.fallback is not None for e in episodes)
    return {
        "alarm_records": int(np.count_nonzero(above_alarm(levels, lv))),
        "alarm_events": sum(events(above_alarm(e.level_m, lv)) for e in episodes),
        "unavoidable_alarms": sum(int(above_alarm(e.level_m[0], lv)) for e in episodes),
        "dry_records": int(np.count_nonzero(dry_running(levels, lv))),
        "dry_events": sum(events(dry_running(e.level_m, lv)) for e in episodes),
        "overflow_records": int(np.count_nonzero(levels >= lv.overflow_m - 1e-9)),
        "overflow_m3": spilled,
        "energy_mwh": energy_kwh / 1000.0,
        "kwh_per_m3": kwh_per_m3,
        "stored_change_m3": stored_m3,
        "energy_corrected_mwh": corrected_energy_kwh(energy_kwh, stored_m3, kwh_per_m3) / 1000.0,
        "level_mean_m": float(levels.mean()),
        "level_std_m": float(levels.std()),
        "starts_per_day": sum(pump_starts(e.power_kw) for e in episodes) / days,
        "fallback_steps": sum(int(np.count_nonzero(e.fallback)) for e in episodes if e.fallback is not None)
        if supervised
        else None,
        "takeovers_per_day": sum(events(e.fallback) for e in episodes if e.fallback is not None) / days
        if supervised
        else None,
        "saving_captured": None,
        "saving_captured_corrected": None,
    }


def money_figures(station: Station, episodes: Sequence[EpisodeResult]) -> dict[str, float | int | None]:
    """Cost and motor figures of a scenario over its episodes (module docstring, second table)."""
    dt_s = station.step_s
    dt_h = dt_s / 3600.0
    steps = sum(e.energy_kwh.size for e in episodes)
    days = max(steps * dt_h / 24.0, 1e-9)
    pumped_m3 = float(sum(e.outflow_m3h.sum() for e in episodes)) * dt_h
    priced = bool(episodes) and all(e.price_per_kwh is not None for e in episodes)
    cost: float | None = None
    if priced:
        cost = float(
            sum(float(np.dot(e.energy_kwh, e.price_per_kwh)) for e in episodes if e.price_per_kwh is not None)
        )
        tariff = station.tariff
        if (
            tariff is not None
            and tariff.demand_charge_per_kw_month
            and all(e.start_utc is not None for e in episodes)
        ):
            times, power = [], []
            for e in episodes:
                assert e.start_utc is not None
                times.append(
                    pd.date_range(e.start_utc, periods=e.energy_kwh.size, freq=pd.Timedelta(seconds=dt_s))
                )
                power.append(e.energy_kwh / dt_h)
            cost += demand_charge(tariff, times[0].append(times[1:]), np.concatenate(power))
    running = [np.asarray(e.power_kw) > 0 for e in episodes]
    starts = (
        np.sum([starts_log(r).sum(axis=0) for r in running], axis=0) if running else np.zeros(station.n_pumps)
    )
    in_service = station.available
    per_pump_day = starts[in_service] / days
    runs: list[float] = []
    rests: list[float] = []
    for r in running:
        a, b = runs_and_rests(r, dt_s)
        runs += a
        rests += b
    hours = (
        np.sum([pump_run_hours(r, dt_s) for r in running], axis=0) if running else np.zeros(station.n_pumps)
    )
    types = station.pump_types
    spread = max(
        (float(np.ptp(hours[(types == t) & in_service])) for t in np.unique(types[in_service])), default=0.0
    )
    n_viol = 0
    for e, r in zip(episodes, running, strict=True):
        n_viol += sum(violations(station, r, e.online).values())
    done: int | None = None
    missed: int | None = None
    if station.cleanout is not None:
        c = station.cleanout
        done, missed = 0, 0
        for e in episodes:
            hit = cleaned(e.level_m, c)
            done += int(np.count_nonzero(hit[1:] & ~hit[:-1]))
            if c.window_h is not None and e.start_utc is not None:
                schedule = CleanoutSchedule.of(station, e.level_m.size - 1, e.start_utc)
                missed += schedule.missed(hit[1:])
                continue
            marks = np.concatenate([[0], np.flatnonzero(hit[1:]) + 1, [e.level_m.size - 1]]) * dt_h
            missed += int(np.floor(np.diff(marks) / c.every_h + 1e-9).sum())
    q_max = station.outflow_max_m3h
    return {
        "cost": cost,
        "cost_per_m3": cost / pumped_m3 if cost is not None and pumped_m3 > 0 else None,
        "starts_per_pump_day_mean": float(per_pump_day.mean()) if per_pump_day.size else 0.0,
        "starts_per_pump_day_max": float(per_pump_day.max()) if per_pump_day.size else 0.0,
        "worst_hour_starts": max((worst_window_starts(r, dt_s) for r in running), default=0),
        "shortest_run_s": min(runs) if runs else None,
        "shortest_rest_s": min(rests) if rests else None,
        "run_hour_spread_h": spread,
        "cleanouts_done": done,
        "cleanouts_missed": missed,
        "limit_violations": n_viol,
        "outflow_limit_steps": None
        if q_max is None
        else int(sum(np.count_nonzero(e.outflow_m3h > q_max + 1e-9) for e in episodes)),
    }


def corrected_energy_kwh(energy_kwh: float, stored_change_m3: float, kwh_per_m3: float | None) -> float:
    """Energy [kWh] with the water left in the tank priced at the scenario's own kWh/m³.

    A scenario that ends with ``stored_change_m3`` more water than it started with has still
    to pump it; one that ends lower has pumped ahead. Without pumping (``kwh_per_m3`` None)
    there is no price to apply and the energy stands.
    """
    return energy_kwh + (stored_change_m3 * kwh_per_m3 if kwh_per_m3 is not None else 0.0)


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
