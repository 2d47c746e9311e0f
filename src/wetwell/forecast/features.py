"""Forecast features of the wastewater intake (DIGEST §3; paper §3.1).

A forecast is *issued* at grid row ``i`` (issue time ``t``), when ``W[i]`` is the latest
value known. It targets ``W[i + k]`` for lead ``k = 1 … H``. Features, all read at or
before ``i`` except the calendar of the target time:

========== ====================================================== ============
name       meaning                                                unit
========== ====================================================== ============
lag1…lagL  ``W[i], W[i-1], …, W[i-L+1]`` (the paper's W(t-1)…W(t-l):  [m³/h]
           the ``L`` most recent values at issue time)
day_lag    ``W[i + k - S]``, the value 24 h before the target time,  [m³/h]
           ``S = 86400 / step_s`` steps (needs ``k <= S``)
cot        change over time, ``(W[i] - W[i-1]) / (t[i] - t[i-1])``   [m³/h per h]
           (the paper's ``(W(m-1) - W(m)) / (t(m-1) - t(m))``)
god        growth or decay, ``(W[i-1] - W[i]) / W[i]`` as printed     [-]
hour       hour of day of the target time, fractional               [h]
weekday    day of week of the target time, Monday = 0               [-]
month      month of the target time, 1…12                           [-]
rain_Xh    rain depth in the ``X`` hours up to the issue time        [mm]
           (rows ``i-n+1 … i``, ``n = X·3600 / step_s``)
rain_fc    forecast rain depth from the issue to the target time     [mm]
           (rows ``i+1 … i+k`` of the rain-forecast series)
========== ====================================================== ============

Calendar values are those of the station's local time (``timezone``, an IANA name; DST
handled by the zone database), the grid itself stays in UTC. Rain series are intensities
[mm/h] on the intake's grid (:func:`rain_on_grid` puts a gauge of any step there).
A feature that would read a missing value (``NaN``: an invalid grid step or a time
before the series starts) is ``NaN``; callers exclude such rows and count them.

Everything here is a pure function of a value array on a uniform grid: the training
path (all rows, one lead at a time) and the control-loop path (one row, all leads)
call the same :func:`feature_block`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.errors import ConfigError, DataError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

CALENDAR = ("hour", "weekday", "month")
RAIN_FORECAST = "rain_fc"
# The exogenous series a feature set may read, by name (intensities on the grid [mm/h]).
EXOG_RAIN = "rain_mm_h"
EXOG_RAIN_FORECAST = "rain_fc_mm_h"

_NS_PER_S = 1_000_000_000
_NS_PER_H = 3600 * _NS_PER_S
_NS_PER_DAY = 86400 * _NS_PER_S


def lag_names(n_lags: int) -> tuple[str, ...]:
    """``("lag1", …, "lagL")``."""
    return tuple(f"lag{j}" for j in range(1, n_lags + 1))


def all_features(n_lags: int) -> tuple[str, ...]:
    """The full feature set of the paper (model M10), in a fixed order."""
    return (*CALENDAR, *lag_names(n_lags), "day_lag", "cot", "god")


def rain_names(windows_h: Sequence[float], forecast: bool = False) -> tuple[str, ...]:
    """``("rain_1h", "rain_6h", …)`` for past sums, plus ``rain_fc`` with a rain forecast."""
    past = tuple(f"rain_{w:g}h" for w in windows_h)
    return (*past, RAIN_FORECAST) if forecast else past


def exog_needed(names: Sequence[str]) -> tuple[str, ...]:
    """The exogenous series (``rain_mm_h``, ``rain_fc_mm_h``) a feature set reads."""
    need = []
    if any(n.startswith("rain_") and n != RAIN_FORECAST for n in names):
        need.append(EXOG_RAIN)
    if RAIN_FORECAST in names:
        need.append(EXOG_RAIN_FORECAST)
    return tuple(need)


def _rain_window_steps(name: str, step_s: float) -> int:
    try:
        hours = float(name[len("rain_") : -1])
    except ValueError:
        raise ConfigError(
            f"unknown feature {name!r}; rain windows are written rain_<hours>h, e.g. rain_3h"
        ) from None
    n = hours * 3600.0 / step_s
    if not 0 < hours <= 24 or abs(n - round(n)) > 1e-9:
        raise ConfigError(
            f"rain window {name!r} is not a whole number of {step_s:g} s steps between one step and 24 h; "
            "choose windows (rain.windows_h) that are multiples of the grid step, at most 24 h"
        )
    return int(round(n))


def ablation_sets(n_lags: int) -> dict[str, tuple[str, ...]]:
    """The feature sets M1–M10 of the paper's ablation (Appendix A, Table A.1)."""
    lags = lag_names(n_lags)
    m7 = (*CALENDAR, *lags, "day_lag")
    return {
        "M1": ("hour",),
        "M2": ("day_lag",),
        "M3": lags,
        "M4": CALENDAR,
        "M5": (*CALENDAR, "cot"),
        "M6": (*CALENDAR, "god"),
        "M7": m7,
        "M8": (*m7, "cot"),
        "M9": (*m7, "god"),
        "M10": (*m7, "cot", "god"),
    }


# The paper's lead-1 LQR scores per ablation set, [m³/h] (Appendix A, Table A.1).
PAPER_ABLATION_M3H: dict[str, tuple[float, float]] = {
    "M1": (1428, 1382),
    "M2": (1077, 1096),
    "M3": (487, 640),
    "M4": (1153, 1109),
    "M5": (1118, 1087),
    "M6": (1117, 1086),
    "M7": (472, 621),
    "M8": (356, 538),
    "M9": (361, 542),
    "M10": (353, 535),
}


def steps_per_day(step_s: float) -> int:
    """Grid steps in 24 h; the step must divide a day evenly."""
    s = 86400.0 / step_s
    if abs(s - round(s)) > 1e-9:
        raise ConfigError(f"step_s = {step_s} s does not divide 24 h; the 24 h lag needs a step that does")
    return int(round(s))


def history_steps(step_s: float, n_lags: int) -> int:
    """Values a single forecast needs, the issue-time value included."""
    return max(steps_per_day(step_s), n_lags, 2)


def check_horizon(step_s: float, horizon: int) -> None:
    """The 24 h lag of the target must lie at or before the issue time."""
    if horizon < 1:
        raise ConfigError(f"horizon must be at least 1 step, got {horizon}")
    if horizon > steps_per_day(step_s):
        raise ConfigError(
            f"horizon {horizon} steps x {step_s} s exceeds 24 h; the 24 h lag would read the future. "
            "Use a shorter horizon."
        )


def infer_step_s(index: pd.DatetimeIndex) -> float:
    """The grid step [s] of a sorted DatetimeIndex: the smallest spacing between rows."""
    if len(index) < 3:
        raise DataError(f"need at least 3 time stamps to infer the step, got {len(index)}")
    diffs = np.diff(index.as_unit("ns").asi8)  # pandas may store s/ms/us; work in ns
    if (diffs <= 0).any():
        bad = int(np.flatnonzero(diffs <= 0)[0])
        raise DataError(
            f"time stamps are not strictly increasing at row {bad + 1} ({index[bad + 1]}); sort and de-duplicate first"
        )
    step_ns = int(diffs.min())
    if (diffs % step_ns).any():
        n_bad = int((diffs % step_ns != 0).sum())
        raise DataError(
            f"{n_bad} spacings are not multiples of the {step_ns / _NS_PER_S:g} s step; the series is not on a "
            "uniform grid — resample it first (`wetwell data` / ingest)"
        )
    return step_ns / _NS_PER_S


def uniform_series(inflow_m3h: pd.Series) -> tuple[pd.Series, float]:
    """The series on its full uniform grid (missing rows become NaN) and its step [s].

    Rows absent from the index are added as NaN, so positional lags stay true time lags;
    they are then excluded and counted like any invalid step.
    """
    if not isinstance(inflow_m3h.index, pd.DatetimeIndex):
        raise DataError(f"the intake series needs a DatetimeIndex, got {type(inflow_m3h.index).__name__}")
    step_s = infer_step_s(inflow_m3h.index)
    s = inflow_m3h.astype(float)
    s.index = pd.DatetimeIndex(s.index).as_unit("ns")
    full = pd.date_range(s.index[0], s.index[-1], freq=pd.Timedelta(seconds=step_s), unit="ns")
    if len(full) != len(s):
        s = s.reindex(full)
    return s, step_s


def local_ns(t_ns: IntArray, timezone: str = "UTC") -> IntArray:
    """Epoch-ns UTC times shifted to the wall clock of ``timezone`` (still int ns) [ns].

    The zone database gives each instant its own offset, so the hour after a DST change
    is right on both sides of it.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if timezone.upper() == "UTC":
        return t
    try:
        idx = pd.DatetimeIndex(t.ravel().astype("datetime64[ns]")).tz_localize("UTC").tz_convert(timezone)
    except Exception as err:  # pytz/zoneinfo raise several types for an unknown zone
        raise ConfigError(
            f"time zone {timezone!r} is not known ({err}); use an IANA name like Europe/Lisbon"
        ) from None
    wall = idx.tz_localize(None).as_unit("ns").asi8
    return np.asarray(wall, dtype=np.int64).reshape(t.shape)


def calendar_of(t_ns: IntArray, timezone: str = "UTC") -> dict[str, FloatArray]:
    """Hour of day [h, fractional], weekday (Mon = 0) and month (1…12) of epoch-ns times,
    on the wall clock of ``timezone``."""
    t_ns = local_ns(t_ns, timezone)
    hour = (t_ns % _NS_PER_DAY) / _NS_PER_H
    days = t_ns // _NS_PER_DAY
    weekday = (days + 3) % 7  # 1970-01-01 was a Thursday
    month = t_ns.astype("datetime64[ns]").astype("datetime64[M]").astype(np.int64) % 12 + 1
    return {"hour": hour.astype(float), "weekday": weekday.astype(float), "month": month.astype(float)}


def _take(w: FloatArray, pos: IntArray) -> FloatArray:
    """``w[pos]`` with NaN where ``pos`` is outside the array."""
    inside = (pos >= 0) & (pos < w.size)
    out = np.full(pos.shape, np.nan)
    out[inside] = w[pos[inside]]
    return out


def feature_block(
    w_m3h: FloatArray,
    t0_ns: int,
    step_s: float,
    issue_idx: IntArray,
    leads: Sequence[int],
    names: Sequence[str],
    timezone: str = "UTC",
    exog: dict[str, FloatArray] | None = None,
) -> FloatArray:
    """Features for each lead at each issue row: shape ``(len(leads), len(issue_idx), len(names))``.

    ``w_m3h`` is the intake on a uniform grid starting at ``t0_ns`` [epoch ns] with step
    ``step_s`` [s]; ``issue_idx`` are the issue rows. Only values at or before each issue
    row are read (see the module table), except ``rain_fc``, which reads the rain
    *forecast* (known at issue time) up to the target. ``exog`` holds the rain series
    (``rain_mm_h``, ``rain_fc_mm_h``) on the same grid [mm/h]; ``timezone`` is the
    station's, for the calendar.
    """
    w = np.asarray(w_m3h, dtype=float)
    idx = np.asarray(issue_idx, dtype=np.int64)
    day = steps_per_day(step_s)
    step_ns = int(round(step_s * _NS_PER_S))
    out = np.empty((len(leads), idx.size, len(names)))
    cur = _take(w, idx)
    prev = _take(w, idx - 1)
    shared: dict[str, FloatArray] = {}
    depth = _exog_depth(exog, names, w.size, step_s)
    for j, name in enumerate(names):
        if name.startswith("lag"):
            shared[name] = _take(w, idx - (int(name[3:]) - 1))
        elif name == "cot":
            shared[name] = (cur - prev) / (step_s / 3600.0)
        elif name == "god":
            with np.errstate(divide="ignore", invalid="ignore"):
                shared[name] = np.where(cur != 0, (prev - cur) / cur, np.nan)
        elif name.startswith("rain_") and name != RAIN_FORECAST:
            n = _rain_window_steps(name, step_s)
            shared[name] = depth[EXOG_RAIN].window(idx + 1 - n, idx + 1)
        elif name not in (*CALENDAR, "day_lag", RAIN_FORECAST):
            raise ConfigError(
                f"unknown feature {name!r}; known: lagN, day_lag, cot, god, rain_<X>h, rain_fc, "
                f"{', '.join(CALENDAR)}"
            )
        if name in shared:
            out[:, :, j] = shared[name]
    lead = np.asarray(leads, dtype=np.int64)
    if lead.size and lead.max() > day:
        k = int(lead[lead > day][0])
        raise ConfigError(f"lead {k} exceeds the {day} steps of 24 h; the 24 h lag would read the future")
    # Every lead at once, (n_leads, n_issue): one calendar conversion (a zone lookup costs
    # the same for one row as for many), not one per lead — the control loop's path.
    target = idx[None, :] + lead[:, None]
    cal = calendar_of(t0_ns + target * step_ns, timezone) if any(n in CALENDAR for n in names) else {}
    for j, name in enumerate(names):
        if name in cal:
            out[:, :, j] = cal[name]
        elif name == "day_lag":
            out[:, :, j] = _take(w, target - day)
        elif name == RAIN_FORECAST:
            out[:, :, j] = depth[EXOG_RAIN_FORECAST].window(
                np.broadcast_to(idx + 1, target.shape), target + 1
            )
    return out


# Rain intensities are summed as integers of this unit [mm/h]: a window sum is then exact,
# whichever row the running sum started from (the batch and the one-row paths start at
# different rows, and trees split between close values, so float rounding would flip them).
_RAIN_UNIT_MM_H = 1e-6


def _dry_zero(x: FloatArray) -> FloatArray:
    """An intensity [mm/h] on the 1e-6 grid of the window sums (interpolation residue gone)."""
    return np.asarray(np.round(x / _RAIN_UNIT_MM_H) * _RAIN_UNIT_MM_H + 0.0, dtype=float)


class _RunningRain:
    """Exact running sums of one rain series: integer units, and a count of missing values."""

    def __init__(self, r_mm_h: FloatArray, step_s: float) -> None:
        miss = ~np.isfinite(r_mm_h)
        units = np.round(np.where(miss, 0.0, r_mm_h) / _RAIN_UNIT_MM_H).astype(np.int64)
        self.units = np.concatenate([[0], np.cumsum(units)])
        self.missing = np.concatenate([[0], np.cumsum(miss)])
        self.mm_per_unit = _RAIN_UNIT_MM_H * step_s / 3600.0

    def window(self, lo: IntArray, hi: IntArray) -> FloatArray:
        """Depth [mm] over rows ``lo … hi-1``; NaN outside the series or over a missing value."""
        n = self.units.size - 1
        inside = (lo >= 0) & (hi <= n) & (lo <= hi)
        out = np.full(lo.shape, np.nan)
        a, b = lo[inside], hi[inside]
        ok = (self.missing[b] - self.missing[a]) == 0
        vals = (self.units[b] - self.units[a]) * self.mm_per_unit
        out[inside] = np.where(ok, vals, np.nan)
        return out


def _exog_depth(
    exog: dict[str, FloatArray] | None, names: Sequence[str], n: int, step_s: float
) -> dict[str, _RunningRain]:
    """Running sums of each rain series a feature set needs (length ``n``, the grid's)."""
    out: dict[str, _RunningRain] = {}
    for key in exog_needed(names):
        if exog is None or key not in exog:
            raise DataError(
                f"features {[x for x in names if x.startswith('rain_')]} need the {key!r} series [mm/h] on the "
                "intake grid; declare the rain gauge (and forecast) in the station file or drop the rain features"
            )
        r = np.asarray(exog[key], dtype=float)
        if r.shape != (n,):
            raise DataError(
                f"{key} has {r.size} values, the intake grid {n}; align it with rain_on_grid first"
            )
        out[key] = _RunningRain(r, step_s)
    return out


def rain_on_grid(rain_mm_h: pd.Series, index: pd.DatetimeIndex) -> FloatArray:
    """A rain series [mm/h] of any step as mean intensities over each step of ``index`` [mm/h].

    Each rain value holds from its time stamp to the next one (the last for one median
    spacing), so depth is conserved: the cumulative depth is piecewise linear and is read
    at the grid's step edges ``[t, t + step)``. A grid step overlapping a missing rain
    value, or outside the rain record, is NaN.
    """
    if not isinstance(rain_mm_h.index, pd.DatetimeIndex) or len(rain_mm_h) < 2:
        raise DataError("the rain series needs a DatetimeIndex and at least 2 values")
    r = rain_mm_h.sort_index()
    if r.index.has_duplicates:
        raise DataError("the rain series has duplicate time stamps; de-duplicate it first")
    t = r.index.as_unit("ns").asi8.astype(np.float64)
    dt = np.diff(t)
    edges = np.concatenate([t, [t[-1] + np.median(dt)]])
    vals = r.to_numpy(dtype=float)
    miss = ~np.isfinite(vals)
    if (vals[~miss] < 0).any():
        raise DataError(
            f"the rain series has {int((vals[~miss] < 0).sum())} negative values; rain is >= 0 mm/h"
        )
    width_h = np.diff(edges) / (_NS_PER_H)
    depth = np.concatenate([[0.0], np.cumsum(np.where(miss, 0.0, vals) * width_h)])
    bad = np.concatenate([[0.0], np.cumsum(miss * np.diff(edges))])
    g = pd.DatetimeIndex(index).as_unit("ns").asi8.astype(np.float64)
    step = float(np.min(np.diff(g))) if g.size > 1 else float(np.median(dt))
    lo, hi = g, g + step
    d = np.interp(hi, edges, depth) - np.interp(lo, edges, depth)
    b = np.interp(hi, edges, bad) - np.interp(lo, edges, bad)
    out = _dry_zero(d / (step / _NS_PER_H))
    out[(b > 0) | (lo < edges[0]) | (hi > edges[-1])] = np.nan
    return np.asarray(out, dtype=float)


def targets(w_m3h: FloatArray, issue_idx: IntArray, lead: int) -> FloatArray:
    """``W[i + k]`` for each issue row ``i`` [m³/h], NaN past the end."""
    return _take(np.asarray(w_m3h, dtype=float), np.asarray(issue_idx, dtype=np.int64) + lead)


def impute_backward(x: FloatArray, names: Sequence[str]) -> tuple[FloatArray, int]:
    """Fill missing features from values known at issue time; returns (filled, rows changed).

    Used only when a forecast is *required* (episodes, the control loop), never in fitting
    or scoring: a missing ``lagj`` takes ``lag(j-1)``; ``day_lag`` takes ``lag1``
    (persistence); ``cot``, ``god`` and the rain sums take 0 (no change, no rain known).
    ``x`` is ``(..., n_features)``.
    A missing ``lag1`` stays missing (nothing is known at issue time).
    """
    out = np.array(x, dtype=float, copy=True)
    before = np.isnan(out).any(axis=-1)
    pos = {n: j for j, n in enumerate(names)}
    n_lags = sum(1 for n in names if n.startswith("lag"))
    for j in range(2, n_lags + 1):
        if f"lag{j}" in pos and f"lag{j - 1}" in pos:
            col, src = pos[f"lag{j}"], pos[f"lag{j - 1}"]
            miss = np.isnan(out[..., col])
            out[..., col][miss] = out[..., src][miss]
    if "day_lag" in pos and "lag1" in pos:
        col = pos["day_lag"]
        miss = np.isnan(out[..., col])
        out[..., col][miss] = out[..., pos["lag1"]][miss]
    for n in ("cot", "god", *(x for x in names if x.startswith("rain_"))):
        if n in pos:
            col = pos[n]
            out[..., col][np.isnan(out[..., col])] = 0.0
    return out, int(before.sum())
