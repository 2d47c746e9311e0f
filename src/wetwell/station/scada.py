"""The historian: turns the station's true trajectory into a SCADA-like record.

Like a real export (DIGEST §1): irregular sampling (most intervals 2 min, some 3, a tail
above 5 min), sensor noise, data outages of hours, and pumps offline for maintenance
(``pumpN_online = 0``). Output columns follow the canonical schema of
``docs/architecture.md``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import MaintenanceModel, RecorderModel, Station

FloatArray = npt.NDArray[np.float64]


def maintenance_online(
    n_steps: int, n_pumps: int, step_s: float, model: MaintenanceModel, rng: np.random.Generator
) -> npt.NDArray[np.bool_]:
    """(n_steps, n_pumps) availability: one pump at a time is taken out for maintenance.

    Outages arrive as a Poisson process of rate ``n_pumps × outages_per_pump_per_year`` and
    never overlap, so the station always keeps all but one pump.
    """
    online = np.ones((n_steps, n_pumps), dtype=bool)
    rate_per_step = n_pumps * model.outages_per_pump_per_year * step_s / (365.25 * 86400.0)
    if rate_per_step <= 0:
        return online
    t = 0
    while True:
        t += int(rng.exponential(1.0 / rate_per_step)) + 1
        if t >= n_steps:
            break
        length = int(rng.exponential(model.duration_days_mean * 86400.0 / step_s)) + 1
        online[t : t + length, rng.integers(n_pumps)] = False
        t += length
    return online


def station_online(station: Station, n_steps: int, rng: np.random.Generator) -> npt.NDArray[np.bool_]:
    """(n_steps, n_pumps) availability of the virtual station: maintenance outages
    (:func:`maintenance_online`), and never a pump the station file marks ``available: false``."""
    online = maintenance_online(n_steps, station.n_pumps, station.step_s, station.virtual.maintenance, rng)
    return online & station.available[None, :]


def sample_times_s(duration_s: float, model: RecorderModel, rng: np.random.Generator) -> FloatArray:
    """Irregular sample times [s from start] covering ``duration_s``, with outages removed.

    Intervals are drawn from ``interval_min`` with ``interval_share``; the remaining share
    falls uniformly in ``long_interval_min``. A few seconds of jitter, as historians have.
    """
    shares = np.asarray(model.interval_share, dtype=float)
    choices = np.append(np.asarray(model.interval_min, dtype=float), np.nan)
    probs = np.append(shares, max(0.0, 1.0 - shares.sum()))
    mean_interval_s = 60.0 * float(
        np.nansum(choices[:-1] * shares) + probs[-1] * np.mean(model.long_interval_min)
    )
    n = int(duration_s / mean_interval_s * 1.1) + 16
    picks = rng.choice(choices.size, size=n, p=probs / probs.sum())
    interval_min = choices[picks]
    long = np.isnan(interval_min)
    interval_min[long] = rng.uniform(*model.long_interval_min, size=int(long.sum()))
    interval_s = interval_min * 60.0 + rng.uniform(-4.0, 4.0, size=n)
    times = np.cumsum(interval_s)
    times = times[times < duration_s]
    # Outages: windows with no record at all.
    years = duration_s / (365.25 * 86400.0)
    n_out = rng.poisson(model.outages_per_year * years)
    if n_out:
        starts = rng.uniform(0.0, duration_s, n_out)
        ends = starts + rng.exponential(model.outage_hours_mean * 3600.0, n_out)
        inside = np.zeros(times.size, dtype=bool)
        for a, b in zip(starts, ends, strict=True):
            inside |= (times >= a) & (times < b)
        times = times[~inside]
    return times


def record(
    station: Station,
    start: pd.Timestamp,
    trajectory: pd.DataFrame,
    online: npt.NDArray[np.bool_],
    rng: np.random.Generator,
) -> pd.DataFrame:
    """Sample ``trajectory`` (one row per control step, indexed 0…N−1 by step) like a historian.

    ``trajectory`` holds the true end-of-step state: ``level_m``, ``inflow_m3h``,
    ``outflow_m3h`` and per pump ``pumpN_power_kw`` and ``pumpN_freq_hz``. Levels are
    interpolated between steps; flows and pump readings hold over their step.
    """
    m = station.virtual.recorder
    step_s = station.step_s
    n = len(trajectory)
    t_s = sample_times_s(n * step_s, m, rng)
    k = np.minimum((t_s // step_s).astype(int), n - 1)
    step_end_s = (np.arange(n) + 1) * step_s
    level_true = trajectory["level_m"].to_numpy()
    level = np.interp(t_s, np.concatenate([[0.0], step_end_s]), np.concatenate([[level_true[0]], level_true]))
    out: dict[str, object] = {
        "timestamp": pd.Timestamp(start) + pd.to_timedelta(np.round(t_s), unit="s"),
        "level_m": level + rng.normal(0.0, m.level_noise_m, t_s.size),
    }
    for col in ("inflow_m3h", "outflow_m3h"):
        v = trajectory[col].to_numpy()[k]
        out[col] = np.maximum(v * (1.0 + rng.normal(0.0, m.flow_noise_frac, t_s.size)), 0.0)
    for i in range(station.n_pumps):
        pcol, fcol, ocol = station.pump_columns(i)
        p = trajectory[pcol].to_numpy()[k]
        running = p > 0
        out[pcol] = np.where(running, np.maximum(p + rng.normal(0.0, m.power_noise_kw, t_s.size), 0.0), 0.0)
        out[fcol] = trajectory[fcol].to_numpy()[k]
        out[ocol] = online[k, i].astype(np.int8)
    return pd.DataFrame(out)


def sampling_shares(timestamps: pd.Series) -> dict[str, float]:
    """Shares of sampling intervals at 2 min, 3 min (to the nearest minute) and above 5 min."""
    dt_min = pd.Series(pd.DatetimeIndex(timestamps)).diff().dt.total_seconds().to_numpy()[1:] / 60.0
    if dt_min.size == 0:
        return {"share_2min": float("nan"), "share_3min": float("nan"), "share_over_5min": float("nan")}
    rounded = np.round(dt_min)
    return {
        "share_2min": float(np.mean(rounded == 2)),
        "share_3min": float(np.mean(rounded == 3)),
        "share_over_5min": float(np.mean(dt_min > 5.5)),
    }
