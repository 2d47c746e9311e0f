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
========== ====================================================== ============

Calendar values are taken from the series' own timestamps (UTC for the ingest grid).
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

_NS_PER_S = 1_000_000_000
_NS_PER_H = 3600 * _NS_PER_S
_NS_PER_DAY = 86400 * _NS_PER_S


def lag_names(n_lags: int) -> tuple[str, ...]:
    """``("lag1", …, "lagL")``."""
    return tuple(f"lag{j}" for j in range(1, n_lags + 1))


def all_features(n_lags: int) -> tuple[str, ...]:
    """The full feature set of the paper (model M10), in a fixed order."""
    return (*CALENDAR, *lag_names(n_lags), "day_lag", "cot", "god")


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


def calendar_of(t_ns: IntArray) -> dict[str, FloatArray]:
    """Hour of day [h, fractional], weekday (Mon = 0) and month (1…12) of epoch-ns times."""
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
) -> FloatArray:
    """Features for each lead at each issue row: shape ``(len(leads), len(issue_idx), len(names))``.

    ``w_m3h`` is the intake on a uniform grid starting at ``t0_ns`` [epoch ns] with step
    ``step_s`` [s]; ``issue_idx`` are the issue rows. Only values at or before each issue
    row are read (see the module table).
    """
    w = np.asarray(w_m3h, dtype=float)
    idx = np.asarray(issue_idx, dtype=np.int64)
    day = steps_per_day(step_s)
    step_ns = int(round(step_s * _NS_PER_S))
    out = np.empty((len(leads), idx.size, len(names)))
    cur = _take(w, idx)
    prev = _take(w, idx - 1)
    shared: dict[str, FloatArray] = {}
    for j, name in enumerate(names):
        if name.startswith("lag"):
            shared[name] = _take(w, idx - (int(name[3:]) - 1))
        elif name == "cot":
            shared[name] = (cur - prev) / (step_s / 3600.0)
        elif name == "god":
            with np.errstate(divide="ignore", invalid="ignore"):
                shared[name] = np.where(cur != 0, (prev - cur) / cur, np.nan)
        elif name not in (*CALENDAR, "day_lag"):
            raise ConfigError(
                f"unknown feature {name!r}; known: lagN, day_lag, cot, god, {', '.join(CALENDAR)}"
            )
        if name in shared:
            out[:, :, j] = shared[name]
    for a, k in enumerate(leads):
        if k > day:
            raise ConfigError(f"lead {k} exceeds the {day} steps of 24 h; the 24 h lag would read the future")
        cal = calendar_of(t0_ns + (idx + k) * step_ns)
        for j, name in enumerate(names):
            if name in cal:
                out[a, :, j] = cal[name]
            elif name == "day_lag":
                out[a, :, j] = _take(w, idx + k - day)
    return out


def targets(w_m3h: FloatArray, issue_idx: IntArray, lead: int) -> FloatArray:
    """``W[i + k]`` for each issue row ``i`` [m³/h], NaN past the end."""
    return _take(np.asarray(w_m3h, dtype=float), np.asarray(issue_idx, dtype=np.int64) + lead)


def impute_backward(x: FloatArray, names: Sequence[str]) -> tuple[FloatArray, int]:
    """Fill missing features from values known at issue time; returns (filled, rows changed).

    Used only when a forecast is *required* (episodes, the control loop), never in fitting
    or scoring: a missing ``lagj`` takes ``lag(j-1)``; ``day_lag`` takes ``lag1``
    (persistence); ``cot`` and ``god`` take 0 (no change). ``x`` is ``(..., n_features)``.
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
    for n in ("cot", "god"):
        if n in pos:
            col = pos[n]
            out[..., col][np.isnan(out[..., col])] = 0.0
    return out, int(before.sum())
