"""Wastewater intake: a stochastic generator, or a series read from a file.

The generator adds, on a uniform time grid:

* dry-weather flow with a daily shape (night low, morning peak, evening shoulder), a
  weekend factor and a seasonal infiltration uplift (wetter winter);
* storms arriving as a Poisson process whose rate follows the season and rises during
  long wet spells; each storm's effective rainfall passes through two linear reservoirs
  (a fast surface response and a slow infiltration response) — the classic
  rainfall–runoff cascade (e.g. Nash, 1957);
* short-term multiplicative variability (an AR(1) process);
* optionally (``gauge=RainGauge(...)``) the rain behind the storms as a gauge would read
  it — the effective rainfall over the contributing area, with a per-storm catchment
  mismatch, per-step gauge noise and light rain that never reaches the sewer — and a
  noisy rain forecast of it (per-storm timing, amount and missed storms).

All functions are pure and vectorised; randomness comes from the ``numpy.random.Generator``
passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd
from scipy.signal import lfilter

from wetwell.config import IntakeModel
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]

_WINTER_PEAK_DOY = 15.0  # mid-January: the wettest time of the (northern) year


def daily_shape(hour_of_day: npt.ArrayLike, amplitude_frac: float) -> FloatArray:
    """Dry-weather diurnal factor, mean 1 over a day [-].

    A two-harmonic profile: minimum around 04:00, main peak late morning, a shoulder in
    the evening (the usual shape of domestic sewage reaching a plant).
    """
    h = np.asarray(hour_of_day, dtype=float)
    w = 2.0 * np.pi / 24.0
    shape = 0.8 * np.cos(w * (h - 11.5)) + 0.35 * np.cos(2 * w * (h - 9.0))
    return 1.0 + amplitude_frac * shape / 1.0


def seasonal_phase(day_of_year: npt.ArrayLike) -> FloatArray:
    """1 at mid-winter, 0 at mid-summer [-]."""
    d = np.asarray(day_of_year, dtype=float)
    return 0.5 * (1.0 + np.cos(2.0 * np.pi * (d - _WINTER_PEAK_DOY) / 365.25))


def linear_reservoir(inflow: FloatArray, dt_s: float, k_h: float) -> FloatArray:
    """Outflow of a linear reservoir of time constant ``k_h`` [h] fed by ``inflow``.

    Exact discretisation for piecewise-constant input: ``Q[n] = a Q[n-1] + (1 - a) I[n]``,
    ``a = exp(-dt / k)``. Volume is conserved (the filter's DC gain is 1).
    """
    a = float(np.exp(-dt_s / (k_h * 3600.0)))
    out: FloatArray = lfilter([1.0 - a], [1.0, -a], inflow)
    return out


@dataclass(frozen=True)
class RainGauge:
    """How a rain gauge and a rain forecast see the generator's storms.

    The storm's effective rainfall [m³/h] spread over ``area_m2`` gives the intensity on
    the catchment [mm/h]. The gauge reads it times a per-storm factor (one gauge is not
    the catchment average; lognormal, ``storm_sd``) and a per-step factor (``step_sd``),
    plus showers of ``drizzle_mm_h`` on a share ``drizzle_share`` of dry steps that are
    lost before reaching the sewer. The forecast moves each storm by a normal timing
    error (``fc_timing_h``), scales it by a lognormal factor (``fc_amount_sd``) and misses
    a share ``fc_miss`` of storms. Defaults are round figures for a 500 ha contributing
    catchment, not fitted to a real gauge.
    """

    area_m2: float = 5.0e6
    storm_sd: float = 0.3
    step_sd: float = 0.3
    drizzle_share: float = 0.02
    drizzle_mm_h: float = 0.4
    fc_timing_h: float = 0.5
    fc_amount_sd: float = 0.4
    fc_miss: float = 0.1


def _pulses(
    n: int, starts: npt.NDArray[np.int64], steps: npt.NDArray[np.int64], level: FloatArray
) -> FloatArray:
    """Sum of rectangular pulses ``level`` over ``[start, start + steps)``, clipped to ``[0, n)``."""
    delta = np.zeros(n + 1)
    s = np.clip(starts, 0, n)
    e = np.clip(starts + steps, 0, n)
    np.add.at(delta, s, level)
    np.add.at(delta, e, -level)
    out: FloatArray = np.cumsum(delta)[:n]
    return np.where(out > 1e-9, out, 0.0)  # the running sum leaves rounding residue


def rain_series(
    starts: npt.NDArray[np.int64],
    duration_steps: npt.NDArray[np.int64],
    intensity_m3h: FloatArray,
    n: int,
    dt_s: float,
    gauge: RainGauge,
    rng: np.random.Generator,
) -> tuple[FloatArray, FloatArray]:
    """Gauge reading and rain forecast [mm/h] of the storms ``(start, duration, intensity)``."""
    mm_h = 1000.0 / gauge.area_m2  # [mm/h] per [m³/h] of effective rain
    k = starts.size
    storm_f = rng.lognormal(-0.5 * gauge.storm_sd**2, gauge.storm_sd, k)
    gauge_mm_h = _pulses(n, starts, duration_steps, intensity_m3h * mm_h * storm_f)
    gauge_mm_h = gauge_mm_h * rng.lognormal(-0.5 * gauge.step_sd**2, gauge.step_sd, n)
    drizzle = (rng.random(n) < gauge.drizzle_share) & (gauge_mm_h == 0)
    gauge_mm_h = gauge_mm_h + drizzle * gauge.drizzle_mm_h
    shift = np.round(rng.normal(0.0, gauge.fc_timing_h * 3600.0 / dt_s, k)).astype(np.int64)
    amount = rng.lognormal(-0.5 * gauge.fc_amount_sd**2, gauge.fc_amount_sd, k)
    hit = rng.random(k) >= gauge.fc_miss
    fc_mm_h = _pulses(n, starts + shift, duration_steps, intensity_m3h * mm_h * amount * hit)
    return gauge_mm_h, fc_mm_h


def _wet_spell_mask(
    n: int, dt_s: float, season: FloatArray, m: IntakeModel, rng: np.random.Generator
) -> FloatArray:
    """1 inside a wet spell, 0 outside. Spells start more often in winter."""
    mask = np.zeros(n)
    years = n * dt_s / (365.25 * 86400.0)
    n_spells = rng.poisson(m.wet_spells_per_year * years)
    if n_spells == 0:
        return mask
    weights = season**2 + 1e-3
    starts = rng.choice(n, size=n_spells, p=weights / weights.sum())
    lengths = rng.exponential(m.wet_spell_days_mean * 86400.0 / dt_s, size=n_spells).astype(int) + 1
    for s, ln in zip(starts, lengths, strict=True):
        mask[s : s + ln] = 1.0
    return mask


def generate_intake(
    model: IntakeModel,
    start: pd.Timestamp,
    n_steps: int,
    dt_s: float,
    rng: np.random.Generator,
    gauge: RainGauge | None = None,
    timezone: str = "UTC",
    gauge_rng: np.random.Generator | None = None,
) -> pd.DataFrame:
    """Synthetic intake on a uniform grid.

    Returns a frame indexed by UTC time with columns ``inflow_m3h`` (the total) and its
    parts ``dry_weather_m3h`` and ``storm_m3h`` [m³/h]; with ``gauge``, also the gauge
    ``rain_mm_h`` and the rain forecast ``rain_fc_mm_h`` [mm/h] (their draws come after
    all others, or from ``gauge_rng`` if given, so the intake of a seed is the same with
    or without them, and so is whatever the caller draws from ``rng`` next). The daily
    and weekly rhythm follows the wall clock of ``timezone`` (people live in local time;
    the index stays UTC).
    """
    if n_steps <= 0:
        raise ValueError(f"n_steps must be positive, got {n_steps}")
    start = pd.Timestamp(start)
    start = start.tz_localize("UTC") if start.tzinfo is None else start.tz_convert("UTC")
    index = pd.date_range(start, periods=n_steps, freq=pd.Timedelta(seconds=dt_s))
    wall = index if timezone.upper() == "UTC" else index.tz_convert(timezone)
    hour = wall.hour.to_numpy() + wall.minute.to_numpy() / 60.0
    season = seasonal_phase(index.day_of_year.to_numpy())
    weekend = wall.day_of_week.to_numpy() >= 5

    dry = (
        model.dry_weather_mean_m3h
        * daily_shape(hour, model.daily_amplitude_frac)
        * np.where(weekend, model.weekend_factor, 1.0)
        * (1.0 + (model.winter_factor - 1.0) * season)
    )

    # Storms: Poisson arrivals with a seasonal, wet-spell-modulated rate.
    wet = _wet_spell_mask(n_steps, dt_s, season, model, rng)
    rate_per_day = (
        model.storms_per_day_summer + (model.storms_per_day_winter - model.storms_per_day_summer) * season
    )
    rate_per_day = rate_per_day * (1.0 + (model.wet_spell_boost - 1.0) * wet)
    p_start = np.clip(rate_per_day * dt_s / 86400.0, 0.0, 1.0)
    starts = np.flatnonzero(rng.random(n_steps) < p_start)
    rain = np.zeros(n_steps)  # effective rainfall reaching the sewer [m³/h]
    duration_steps = np.zeros(0, dtype=np.int64)
    intensity = np.zeros(0)
    if starts.size:
        duration_steps = np.maximum(
            1, (rng.gamma(2.0, model.storm_duration_h_mean / 2.0, starts.size) * 3600.0 / dt_s).astype(int)
        )
        # Peak of the fast response above dry weather, heavy-tailed (lognormal, cv ≈ 0.9).
        peak = model.storm_peak_mean_m3h * rng.lognormal(-0.35, 0.8, starts.size)
        duration_h = duration_steps * dt_s / 3600.0
        # Rain intensity that makes the fast reservoir reach `peak` at the end of the pulse.
        reach = 1.0 - np.exp(-duration_h / model.fast_response_h)
        intensity = peak / np.maximum(reach * (1.0 - model.slow_share), 1e-6)
        delta = np.zeros(n_steps + 1)
        np.add.at(delta, starts, intensity)
        np.add.at(delta, np.minimum(starts + duration_steps, n_steps), -intensity)
        rain = np.cumsum(delta)[:n_steps]
    fast = linear_reservoir(rain * (1.0 - model.slow_share), dt_s, model.fast_response_h)
    slow = linear_reservoir(rain * model.slow_share, dt_s, model.slow_response_h)
    storm = fast + slow

    # Short-term variability: AR(1) with a 10-minute correlation time.
    phi = float(np.exp(-dt_s / 600.0))
    eps = rng.normal(0.0, model.noise_frac * np.sqrt(1.0 - phi**2), n_steps)
    ar: FloatArray = lfilter([1.0], [1.0, -phi], eps)
    total = np.clip((dry + storm) * (1.0 + ar), 0.05 * model.dry_weather_mean_m3h, model.max_m3h)
    cols = {"inflow_m3h": total, "dry_weather_m3h": dry, "storm_m3h": storm}
    if gauge is not None:
        cols["rain_mm_h"], cols["rain_fc_mm_h"] = rain_series(
            starts, duration_steps.astype(np.int64), intensity, n_steps, dt_s, gauge, gauge_rng or rng
        )
    return pd.DataFrame(cols, index=pd.DatetimeIndex(index, name="timestamp"))


def read_intake(path: str | Path, column: str = "inflow_m3h") -> pd.Series:
    """A measured intake series [m³/h] from CSV or Parquet with a ``timestamp`` column.

    Naive timestamps are taken as UTC. The series is sorted; duplicate times are an error
    (resolve them with ``wetwell ingest`` first).
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{p}: intake file not found")
    frame = pd.read_parquet(p) if p.suffix.lower() in {".parquet", ".pq"} else pd.read_csv(p)
    for needed in ("timestamp", column):
        if needed not in frame.columns:
            raise DataError(
                f"{p}: no column {needed!r} (found {list(frame.columns)[:8]}); the intake file needs "
                f"'timestamp' and {column!r} [m³/h]"
            )
    ts = pd.to_datetime(frame["timestamp"], utc=True, errors="coerce")
    if ts.isna().any():
        rows = np.flatnonzero(ts.isna().to_numpy())[:5].tolist()
        raise DataError(f"{p}: column 'timestamp' has unparseable values at rows {rows}; use ISO 8601")
    values = pd.to_numeric(frame[column], errors="coerce")
    series = pd.Series(
        values.to_numpy(dtype=float), index=pd.DatetimeIndex(ts, name="timestamp"), name="inflow_m3h"
    )
    series = series.sort_index()
    if series.index.has_duplicates:
        raise DataError(f"{p}: duplicate timestamps; run `wetwell ingest` to resolve them first")
    return series
