"""A fast synthetic SCADA export in the canonical schema, for tests and the ingest benchmark.

Not a model of the station (that is ``wetwell simulate``): signals only need the shape of a
real export — irregular sampling (DIGEST §1: 68.9 % at 2 min, 16.1 % at 3 min, 8.5 % above
5 min), a daily intake cycle, noisy level and flows, pumps that start and stop, and a few
recorder outages.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from wetwell.config import Station

#: Sampling intervals [s] and their shares; the share above 5 min is drawn from 5–9 min.
_INTERVALS_S = np.array([120.0, 180.0, 240.0])
_SHARES = np.array([0.689, 0.161, 0.065])


def sampling_times_s(
    n_records: int, rng: np.random.Generator, outages: int = 0, outage_s: float = 6 * 3600.0
):
    """Record times [s from the start] with the paper's mix of intervals and ``outages`` long holes."""
    u = rng.random(n_records - 1)
    cum = np.cumsum(_SHARES)
    dt = np.where(u < cum[0], _INTERVALS_S[0], np.where(u < cum[1], _INTERVALS_S[1], _INTERVALS_S[2]))
    long = u >= cum[-1]
    dt[long] = rng.uniform(300.0, 540.0, int(long.sum()))
    if outages:
        dt[rng.choice(dt.size, size=outages, replace=False)] = outage_s * rng.uniform(0.5, 1.5, outages)
    return np.concatenate([[0.0], np.cumsum(dt)])


def synthetic_history(
    station: Station,
    n_records: int,
    rng: np.random.Generator,
    start: str = "2013-09-01T00:00:00Z",
    outages: int = 0,
) -> pd.DataFrame:
    """A canonical SCADA record of ``n_records`` rows: ``timestamp`` (UTC) and every canonical column."""
    t_s = sampling_times_s(n_records, rng, outages)
    hours = t_s / 3600.0
    daily = 1.0 + 0.3 * np.sin(2 * np.pi * (hours - 6.0) / 24.0)
    inflow = 6500.0 * daily * (1.0 + 0.03 * rng.standard_normal(n_records))
    level = (
        station.levels.setpoint_m
        + 0.3 * np.sin(2 * np.pi * hours / 5.0)
        + 0.01 * rng.standard_normal(n_records)
    )
    outflow = inflow * (1.0 + 0.02 * rng.standard_normal(n_records))
    data: dict[str, object] = {
        "timestamp": pd.Timestamp(start) + pd.to_timedelta(np.round(t_s), unit="s"),
        "level_m": level,
        "inflow_m3h": inflow,
        "outflow_m3h": outflow,
    }
    # Pumps needed follow the intake; each runs at a power and frequency that vary a little.
    needed = np.clip(np.ceil(inflow / 3500.0), 1, station.n_pumps)
    for i, pump in enumerate(station.pumps):
        power, freq, online = station.pump_columns(i)
        running = needed > i
        if pump.drive.kind == "vfd":
            f_run = np.clip(
                45.0 + 3.0 * rng.standard_normal(n_records), pump.drive.min_freq_hz, pump.drive.max_freq_hz
            )
        else:
            f_run = np.full(n_records, pump.drive.rated_freq_hz)
        f_hz = np.where(running, f_run, 0.0)
        data[power] = np.where(
            running, pump.rated_power_kw * (f_hz / pump.drive.rated_freq_hz) ** 3, 0.0
        ) + np.where(running, 0.5 * rng.standard_normal(n_records), 0.0)
        data[freq] = f_hz
        data[online] = np.ones(n_records, dtype=np.int8)
    return pd.DataFrame(data)
