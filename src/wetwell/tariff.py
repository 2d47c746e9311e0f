"""What energy costs: a station's tariff as prices on any time grid, and what is known when.

The station file's ``tariff:`` (:class:`wetwell.config.Tariff`) is either a time-of-use table in
local time (weekdays, holidays, seasons) or a price series read from a file at any step. This
module turns either into prices [currency/kWh]:

* :func:`price_at` — the price in force at each instant (UTC);
* :func:`step_prices` — the time-mean price over each control step ``[t, t + dt_s)``, so a
  15-min price series on an hourly step, or an hourly one on a 2-min step, is priced right;
* :func:`known_until` / :func:`prices_ahead` — the day-ahead rule: which of the next prices a
  controller may see at a given moment, and the view it gets (unknown prices are shown as the
  same time a day earlier, the newest price known for that time of day);
* :func:`energy_cost`, :func:`demand_charge` — cost of an energy series, and the charge on each
  local month's peak of step-mean power.

:func:`day_ahead_prices` generates a seeded price series with the daily and weekly shape of a
European day-ahead market, and :func:`write_price_series` writes it with its unit in the
column name (``price_eur_per_mwh``), ready for ``tariff.series``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import WEEKDAYS, Tariff, TouPeriod
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]

#: Longest sub-step used to average a price over a control step [s]; prices change on minute marks.
PRICE_SUBSTEP_S = 60.0


def _utc(times: pd.DatetimeIndex | pd.Series | npt.ArrayLike) -> pd.DatetimeIndex:
    idx = pd.DatetimeIndex(times)
    return idx.tz_localize("UTC") if idx.tz is None else idx.tz_convert("UTC")


# ---------------------------------------------------------------- time-of-use


def _period_mask(
    period: TouPeriod, local: pd.DatetimeIndex, holiday: npt.NDArray[np.bool_]
) -> npt.NDArray[np.bool_]:
    hour = local.hour.to_numpy() + local.minute.to_numpy() / 60.0 + local.second.to_numpy() / 3600.0
    a, b = period.from_h, period.to_h
    mask = (hour >= a) & (hour < b) if a < b else (hour >= a) | (hour < b)
    if period.days is not None:
        day_names = np.asarray(WEEKDAYS)[local.day_of_week.to_numpy()]
        on_day = np.isin(day_names, [d for d in period.days if d != "holiday"]) & ~holiday
        if "holiday" in period.days:
            on_day |= holiday
        mask &= on_day
    if period.months is not None:
        mask &= np.isin(local.month.to_numpy(), period.months)
    return np.asarray(mask)


def _tou_prices(tariff: Tariff, times_utc: pd.DatetimeIndex) -> FloatArray:
    assert tariff.time_of_use is not None
    local = times_utc.tz_convert(tariff.timezone)
    holiday = np.isin(local.date, np.asarray(tariff.holidays, dtype=object))
    price = np.full(len(local), float(tariff.time_of_use.default_per_kwh))
    done = np.zeros(len(local), dtype=bool)
    for period in tariff.time_of_use.periods:  # the first period that matches wins
        m = _period_mask(period, local, holiday) & ~done
        price[m] = period.price_per_kwh
        done |= m
    return price


# ---------------------------------------------------------------- price series


def read_price_series(tariff: Tariff) -> pd.Series:
    """The tariff's price file as a series [currency/kWh] on a sorted UTC index.

    Naive timestamps are UTC. Refuses missing columns, unparseable or duplicate times and
    missing prices, naming the file and the rows.
    """
    assert tariff.series is not None
    src = tariff.series
    path = Path(src.file)
    if not path.is_file():
        raise DataError(f"{path}: price file not found (station file, tariff.series.file); fix the path")
    frame = pd.read_parquet(path) if path.suffix.lower() == ".parquet" else pd.read_csv(path)
    for col in ("timestamp", src.column):
        if col not in frame.columns:
            raise DataError(
                f"{path}: no column {col!r} (columns: {list(frame.columns)}); the price file needs "
                f"'timestamp' and the price column named in tariff.series.column"
            )
    ts = pd.to_datetime(frame["timestamp"], utc=True, errors="coerce")
    bad = np.flatnonzero(ts.isna().to_numpy())
    if bad.size:
        raise DataError(
            f"{path}: column 'timestamp' has unparseable values at rows {(bad[:5] + 2).tolist()}; use ISO 8601"
        )
    values = pd.to_numeric(frame[src.column], errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raise DataError(
            f"{path}: column {src.column!r} has {bad.size} missing or non-numeric prices (rows "
            f"{(bad[:5] + 2).tolist()}); fill them in — a price cannot be guessed"
        )
    series = pd.Series(values, index=pd.DatetimeIndex(ts)).sort_index()
    if series.index.has_duplicates:
        dup = series.index[series.index.duplicated()][:3]
        raise DataError(f"{path}: duplicate timestamps {[str(d) for d in dup]}; one price per time")
    if src.unit == "per_mwh":
        series = series / 1000.0
    return series


def _series_prices(tariff: Tariff, times_utc: pd.DatetimeIndex, series: pd.Series) -> FloatArray:
    idx = series.index
    if len(idx) < 2:
        raise DataError(
            f"{tariff.series.file if tariff.series else '?'}: a price series needs at least 2 rows"
        )
    last_step = idx[-1] - idx[-2]
    end = idx[-1] + last_step
    outside = (times_utc < idx[0]) | (times_utc >= end)
    if outside.any():
        first = times_utc[outside][0]
        raise DataError(
            f"{tariff.series.file if tariff.series else '?'}: no price for {first} "
            f"({int(outside.sum())} instants outside the series {idx[0]} … {end}); "
            "extend the price file to cover every day you run"
        )
    pos = idx.searchsorted(times_utc, side="right") - 1
    return np.asarray(series.to_numpy()[pos], dtype=float)


# ---------------------------------------------------------------- prices on a grid


@dataclass(frozen=True)
class PriceBook:
    """A tariff ready to price instants: the table, or the series read once."""

    tariff: Tariff
    series: pd.Series | None = None

    @classmethod
    def of(cls, tariff: Tariff) -> PriceBook:
        return cls(tariff, read_price_series(tariff) if tariff.series is not None else None)

    def price_at(self, times_utc: pd.DatetimeIndex | npt.ArrayLike) -> FloatArray:
        """The price in force at each instant [currency/kWh]."""
        t = _utc(times_utc)
        if self.series is not None:
            return _series_prices(self.tariff, t, self.series)
        return _tou_prices(self.tariff, t)

    def step_prices(self, start_utc: pd.DatetimeIndex | npt.ArrayLike, dt_s: float) -> FloatArray:
        """Time-mean price over each step ``[t, t + dt_s)`` [currency/kWh], (N,) for N step starts."""
        t = _utc(start_utc)
        n_sub = max(1, int(np.ceil(dt_s / PRICE_SUBSTEP_S)))
        offsets = pd.to_timedelta((np.arange(n_sub) + 0.5) * (dt_s / n_sub), unit="s")
        t_ns = t.as_unit("ns").asi8
        grid = pd.DatetimeIndex((t_ns[:, None] + offsets.as_unit("ns").asi8[None, :]).ravel(), tz="UTC")
        return self.price_at(grid).reshape(len(t), n_sub).mean(axis=1)


def price_at(tariff: Tariff, times_utc: pd.DatetimeIndex | npt.ArrayLike) -> FloatArray:
    """The price in force at each instant [currency/kWh] (a series is read from its file)."""
    return PriceBook.of(tariff).price_at(times_utc)


def step_prices(tariff: Tariff, start_utc: pd.DatetimeIndex | npt.ArrayLike, dt_s: float) -> FloatArray:
    """Time-mean price over each control step [currency/kWh]; see :meth:`PriceBook.step_prices`."""
    return PriceBook.of(tariff).step_prices(start_utc, dt_s)


# ---------------------------------------------------------------- what is known when


def known_until(tariff: Tariff, now_utc: pd.Timestamp) -> pd.Timestamp:
    """The end (UTC, exclusive) of the prices known at ``now_utc`` under the tariff's rule.

    ``all``: far in the future. ``day_ahead``: local midnight after tomorrow once the local
    time has reached ``publish_h``, else the local midnight after today (DST-safe: midnights
    are taken in local time, then converted).
    """
    now = pd.Timestamp(now_utc)
    now = now.tz_localize("UTC") if now.tzinfo is None else now.tz_convert("UTC")
    if tariff.rule == "all":
        return pd.Timestamp.max.tz_localize("UTC")
    local = now.tz_convert(tariff.timezone)
    hour = local.hour + local.minute / 60.0 + local.second / 3600.0
    days = 2 if hour >= tariff.publish_h else 1
    day = local.normalize().tz_localize(None) + pd.Timedelta(days=days)
    return (
        pd.Timestamp(day)
        .tz_localize(tariff.timezone, nonexistent="shift_forward", ambiguous=False)
        .tz_convert("UTC")
    )


def prices_ahead(
    book: PriceBook, now_utc: pd.Timestamp, dt_s: float, horizon: int
) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """The step prices a controller sees at ``now_utc``: this step and ``horizon`` steps ahead.

    Returns ``(prices (horizon + 1,), known (horizon + 1,))``. A step that starts at or after
    :func:`known_until` is not yet published: it is shown as the price 24 h earlier (repeated
    back until a known day), the usual naive forecast of a day-ahead price.
    """
    now = pd.Timestamp(now_utc)
    now = now.tz_localize("UTC") if now.tzinfo is None else now.tz_convert("UTC")
    starts = now + pd.to_timedelta(np.arange(horizon + 1) * dt_s, unit="s")
    limit = known_until(book.tariff, now)
    known = np.asarray(starts < limit)
    shown = pd.DatetimeIndex(starts)
    stale = np.asarray(shown >= limit)
    while stale.any():
        shown = shown.where(~stale, shown - pd.Timedelta(days=1))
        stale = np.asarray(shown >= limit)
    return book.step_prices(shown, dt_s), known


# ---------------------------------------------------------------- cost


def energy_cost(energy_kwh: npt.ArrayLike, price_per_kwh: npt.ArrayLike) -> float:
    """Σ energy [kWh] × price [currency/kWh] → [currency]."""
    return float(np.sum(np.asarray(energy_kwh, dtype=float) * np.asarray(price_per_kwh, dtype=float)))


def demand_charge(
    tariff: Tariff, start_utc: pd.DatetimeIndex | npt.ArrayLike, power_kw: npt.ArrayLike
) -> float:
    """Σ over local calendar months of (peak step-mean power [kW]) × ``demand_charge_per_kw_month``."""
    if not tariff.demand_charge_per_kw_month:
        return 0.0
    t = _utc(start_utc).tz_convert(tariff.timezone)
    p = pd.Series(np.asarray(power_kw, dtype=float), index=t)
    peaks = p.groupby([t.year, t.month]).max()
    return float(peaks.sum() * tariff.demand_charge_per_kw_month)


# ---------------------------------------------------------------- a day-ahead market, generated


@dataclass(frozen=True)
class DayAheadShape:
    """Parameters of :func:`day_ahead_prices` (ours; sized to a European day-ahead market).

    ``hourly_shape`` (24,) multiplies the day's level by local hour: a night trough, a morning
    peak, a midday dip where solar power floods the market and a higher evening peak.
    Weekends are ``weekend_factor`` lower. The daily level is log-normal AR(1)
    (``level_phi``, ``level_sigma``); each price step carries log-normal AR(1) noise
    (``noise_phi``, ``noise_sigma``) and, with probability ``spike_prob``, a spike of
    ``spike_factor``.
    """

    mean_per_mwh: float = 85.0
    hourly_shape: tuple[float, ...] = (
        0.80, 0.76, 0.73, 0.72, 0.73, 0.78, 0.90, 1.08, 1.18, 1.10, 0.98, 0.88,
        0.80, 0.76, 0.78, 0.86, 0.98, 1.14, 1.30, 1.38, 1.32, 1.18, 1.02, 0.90,
    )  # fmt: skip
    weekend_factor: float = 0.85
    level_phi: float = 0.8
    level_sigma: float = 0.15
    noise_phi: float = 0.7
    noise_sigma: float = 0.08
    spike_prob: float = 0.002
    spike_factor: float = 2.5


def day_ahead_prices(
    start: str | pd.Timestamp,
    days: int,
    dt_s: float,
    rng: np.random.Generator,
    timezone: str = "UTC",
    shape: DayAheadShape | None = None,
) -> pd.DataFrame:
    """A seeded day-ahead price series: ``timestamp`` (UTC) and ``price_eur_per_mwh``.

    ``start`` is a local date (midnight in ``timezone``); ``days`` local days at a step of
    ``dt_s`` [s] (900: the market's 15-min time units; 3600: hourly). Shape in local time.
    """
    sh = shape if shape is not None else DayAheadShape()
    if len(sh.hourly_shape) != 24:
        raise ValueError(f"hourly_shape needs 24 values, got {len(sh.hourly_shape)}")
    if days < 1 or dt_s <= 0 or 86400 % dt_s:
        raise ValueError(f"days must be ≥ 1 and dt_s divide a day; got days={days}, dt_s={dt_s}")
    t0 = pd.Timestamp(start)
    t0 = (t0.tz_localize(timezone) if t0.tzinfo is None else t0.tz_convert(timezone)).normalize()
    end = (t0.tz_localize(None) + pd.Timedelta(days=days)).tz_localize(timezone)
    times = pd.date_range(
        t0.tz_convert("UTC"), end.tz_convert("UTC"), freq=pd.Timedelta(seconds=dt_s), inclusive="left"
    )
    local = times.tz_convert(timezone)
    day_index = np.asarray((local.tz_localize(None).normalize() - t0.tz_localize(None)).days)
    level = np.empty(days)
    x = rng.normal(0.0, sh.level_sigma / np.sqrt(1 - sh.level_phi**2))
    for d in range(days):
        level[d] = x
        x = sh.level_phi * x + rng.normal(0.0, sh.level_sigma)
    hour = local.hour.to_numpy() + local.minute.to_numpy() / 60.0
    # shapes normalised to a mean of 1 over a day and over a week, so prices average mean_per_mwh
    shape_24 = np.asarray(sh.hourly_shape + sh.hourly_shape[:1]) / np.mean(sh.hourly_shape)
    daily = np.interp(hour, np.arange(25), shape_24)
    weekend = np.where(local.day_of_week.to_numpy() >= 5, sh.weekend_factor, 1.0)
    weekend = weekend / ((5 + 2 * sh.weekend_factor) / 7)
    noise = np.empty(len(times))
    e = 0.0
    for k in range(len(times)):
        e = sh.noise_phi * e + rng.normal(0.0, sh.noise_sigma)
        noise[k] = e
    spikes = np.where(rng.random(len(times)) < sh.spike_prob, sh.spike_factor, 1.0)
    # the log-normal factors are centred on 1 in the mean
    centre = sh.level_sigma**2 / (2 * (1 - sh.level_phi**2)) + sh.noise_sigma**2 / (2 * (1 - sh.noise_phi**2))
    price = sh.mean_per_mwh * daily * weekend * np.exp(level[day_index] + noise - centre) * spikes
    return pd.DataFrame({"timestamp": times, "price_eur_per_mwh": np.round(price, 2)})


def write_price_series(frame: pd.DataFrame, path: str | Path) -> Path:
    """Write a price series (CSV, or Parquet by suffix), timestamps in ISO 8601 UTC; atomically."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    out = frame.copy()
    if p.suffix.lower() == ".parquet":
        out.to_parquet(tmp, index=False)
    else:
        out["timestamp"] = pd.DatetimeIndex(out["timestamp"]).strftime("%Y-%m-%dT%H:%M:%SZ")
        out.to_csv(tmp, index=False)
    tmp.replace(p)
    return p


def price_feed(
    book: PriceBook, start_utc: pd.Timestamp, dt_s: float, steps_ahead: int
) -> Callable[[int], FloatArray]:
    """``k → prices_ahead(...)[0]`` for a run that starts at ``start_utc``: the ``price_fn`` of
    :func:`wetwell.station.simulate.run_closed_loop` and the ``price_kK`` columns of an observation."""
    t0 = pd.Timestamp(start_utc)
    t0 = t0.tz_localize("UTC") if t0.tzinfo is None else t0.tz_convert("UTC")

    def feed(k: int) -> FloatArray:
        return prices_ahead(book, t0 + pd.Timedelta(seconds=k * dt_s), dt_s, steps_ahead)[0]

    return feed


def price_rows(
    book: PriceBook, start_utc: pd.DatetimeIndex | npt.ArrayLike, dt_s: float, steps_ahead: int
) -> FloatArray:
    """:func:`prices_ahead` for many moments at once: (N, steps_ahead + 1) [currency/kWh].

    Row i holds the step prices from ``start_utc[i]`` on, each as known at ``start_utc[i]``
    (an unpublished step shown as the price 24 h earlier, repeated back until known) — what an
    environment gives its agent at every recorded step.
    """
    t = _utc(start_utc)
    lead = pd.to_timedelta(np.arange(steps_ahead + 1) * dt_s, unit="s").as_unit("ns").asi8
    starts = t.as_unit("ns").asi8[:, None] + lead[None, :]
    if book.tariff.rule == "all":
        shown = starts
    else:
        local = t.tz_convert(book.tariff.timezone)
        hour = local.hour.to_numpy() + local.minute.to_numpy() / 60.0 + local.second.to_numpy() / 3600.0
        days = np.where(hour >= book.tariff.publish_h, 2, 1)
        midnight = local.tz_localize(None).normalize() + pd.to_timedelta(days, unit="D")
        limit = (
            pd.DatetimeIndex(midnight)
            .tz_localize(book.tariff.timezone, nonexistent="shift_forward", ambiguous=False)
            .tz_convert("UTC")
            .as_unit("ns")
            .asi8
        )
        day_ns = 86400 * 10**9
        late = np.maximum(starts - limit[:, None], 0)
        shown = starts - np.ceil(late / day_ns).astype(np.int64) * day_ns  # back whole days until known
    flat = pd.DatetimeIndex(shown.ravel(), tz="UTC")
    return book.step_prices(flat, dt_s).reshape(starts.shape)
