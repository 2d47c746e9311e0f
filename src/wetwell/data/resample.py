"""Irregular SCADA records → a uniform time grid, preserving volumes.

Each record holds its value until the next record of the same signal (zero-order hold, the
way a SCADA historian stores "last value"), unless the two are more than the gap tolerance
apart: then the interval between them is a gap and holds nothing. A grid step
``[T, T + step_s)`` carries the time-weighted mean of the held values over the part of it that
is covered, so ``mean × covered time`` is exactly the integral of the record (for a flow, the
volume) — no interpolation, nothing invented. A step is valid for a signal only when it is
covered in full.

Steps are labelled by their start and aligned to whole multiples of ``step_s`` from the Unix
epoch, so two files of the same period share the grid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
import pandas as pd

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: The smoothed view the outflow model is fitted on: 4-min means (DIGEST §4).
VIEW_STEP_S: Final = 240.0

_NS: Final = 1_000_000_000
#: Covered time within this of the full step counts as full (float round-off) [s].
_COVER_EPS_S: Final = 1e-6


@dataclass(frozen=True)
class Resampled:
    """Time-weighted means on a uniform grid.

    ``timestamps_ns`` (n,) step starts [ns since epoch, UTC]; ``means[name]`` (n,) the mean over
    the covered part of each step (NaN where nothing is covered); ``covered_s[name]`` (n,) the
    covered time of each step [s]; ``step_s`` the grid step [s].
    """

    timestamps_ns: IntArray
    means: dict[str, FloatArray]
    covered_s: dict[str, FloatArray]
    step_s: float

    def full(self, name: str) -> BoolArray:
        """Steps fully covered by records of ``name``."""
        return np.asarray(self.covered_s[name] >= self.step_s - _COVER_EPS_S, dtype=bool)


def grid_edges_ns(first_ns: int, last_ns: int, step_s: float) -> IntArray:
    """Edges of the steps that cover ``[first_ns, last_ns]``, aligned to multiples of the step."""
    step_ns = int(round(step_s * _NS))
    start = (first_ns // step_ns) * step_ns
    n = max(1, -(-(last_ns - start) // step_ns))
    return start + step_ns * np.arange(n + 1, dtype=np.int64)


@dataclass(frozen=True)
class HoldLayout:
    """What every signal on the same records and grid shares, computed once.

    ``dt`` (n-1,) record intervals [s]; ``held`` (n-1,) True where an interval is within the
    gap tolerance; ``cum_covered`` (n,) cumulative held time [s]; for each edge, ``j`` the
    record interval it falls in (clipped to the records) and ``lead`` [s] from that
    interval's start.
    """

    dt: FloatArray
    held: BoolArray
    cum_covered: FloatArray
    j: IntArray
    lead: FloatArray


def _cumsum0(x: FloatArray) -> FloatArray:
    """``[0, x0, x0 + x1, …]`` (n + 1,) without an intermediate copy."""
    out = np.empty(x.size + 1)
    out[0] = 0.0
    np.cumsum(x, out=out[1:])
    return out


def hold_layout(times_s: FloatArray, edges_s: FloatArray, gap_tolerance_s: float) -> HoldLayout:
    """The shared part of :func:`hold_integrals` for ``times_s`` (sorted, ≥ 2 records)."""
    dt = np.diff(times_s)
    held = dt <= gap_tolerance_s
    # Edges outside the records are clipped to them: nothing is held before the first record
    # or after the last, so the cumulative integrals are flat there.
    clipped = np.clip(edges_s, times_s[0], times_s[-1])
    j = np.searchsorted(times_s, clipped, side="right") - 1
    np.clip(j, 0, times_s.size - 2, out=j)
    clipped -= times_s[j]
    return HoldLayout(dt=dt, held=held, cum_covered=_cumsum0(np.where(held, dt, 0.0)), j=j, lead=clipped)


def hold_integrals(
    times_s: FloatArray,
    values: FloatArray,
    edges_s: FloatArray,
    gap_tolerance_s: float,
    layout: HoldLayout | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Integral of the zero-order hold of ``values`` over each interval between ``edges_s``.

    ``times_s`` sorted, strictly increasing [s]. A NaN record does not break the hold: the
    last finite value holds until the next finite record, if the two are no more than
    ``gap_tolerance_s`` [s] apart; a longer hold is a gap. ``layout`` is :func:`hold_layout`
    of the same times, edges and tolerance (computed here if not given).
    Returns ``(integral [unit·s], covered [s])`` per interval, shape ``(len(edges_s) - 1,)``.
    """
    n = times_s.size
    if n < 2:
        return np.zeros(edges_s.size - 1), np.zeros(edges_s.size - 1)
    lay = layout if layout is not None else hold_layout(times_s, edges_s, gap_tolerance_s)
    return _integrals(times_s, values, gap_tolerance_s, lay)


def _integrals(
    times_s: FloatArray, values: FloatArray, gap_tolerance_s: float, lay: HoldLayout
) -> tuple[FloatArray, FloatArray]:
    """:func:`hold_integrals` on a layout (≥ 2 records)."""
    n = times_s.size
    finite = np.isfinite(values)
    if finite.all():
        held, cum_c = lay.held, lay.cum_covered
        rate = np.where(held, values[:-1], 0.0)
    else:
        # For record interval i = [t[i], t[i+1]): the last finite record at or before i and
        # the first finite record after i; the hold spans from the one to the other.
        last = np.where(finite[:-1], np.arange(n - 1), -1)
        np.maximum.accumulate(last, out=last)
        nxt = np.where(finite, np.arange(n), n)[::-1]
        np.minimum.accumulate(nxt, out=nxt)
        nxt = nxt[::-1][1:]
        span = times_s[np.minimum(nxt, n - 1)]
        span -= times_s[np.maximum(last, 0)]
        held = (last >= 0) & (nxt < n) & (span <= gap_tolerance_s)
        del nxt, span
        cum_c = _cumsum0(np.where(held, lay.dt, 0.0))
        rate = np.where(held, values[np.maximum(last, 0)], 0.0)
        del last
    rate_j = rate[lay.j]
    f_edge = _cumsum0(rate * lay.dt)[lay.j]
    f_edge += rate_j * lay.lead
    del rate, rate_j
    c_edge = cum_c[lay.j] + np.where(held[lay.j], lay.lead, 0.0)
    return np.diff(f_edge), np.diff(c_edge)


class HoldGrid:
    """One uniform grid over one set of records: resample signal after signal on it.

    ``times_ns`` sorted, unique record times [ns, UTC]; ``step_s`` [s] the grid step;
    ``gap_tolerance_s`` [s] the longest hold bridged; the grid spans the records unless
    ``edges_ns`` is given. The layout (:func:`hold_layout`) is computed once, so each signal
    costs a few passes over its records and no more memory than its own result.
    """

    def __init__(
        self,
        times_ns: IntArray,
        step_s: float,
        gap_tolerance_s: float,
        edges_ns: IntArray | None = None,
    ) -> None:
        if times_ns.size == 0:
            raise ValueError("no records to resample")
        if edges_ns is None:
            edges_ns = grid_edges_ns(int(times_ns[0]), int(times_ns[-1]), step_s)
        self.step_s = float(step_s)
        self.gap_tolerance_s = float(gap_tolerance_s)
        self.timestamps_ns: IntArray = edges_ns[:-1].copy()
        origin = int(edges_ns[0])
        # Seconds from the grid origin keep float64 exact to well below a microsecond.
        self._t_s = (times_ns - origin) / _NS
        edges_s = (edges_ns - origin) / _NS
        self._layout = hold_layout(self._t_s, edges_s, gap_tolerance_s) if times_ns.size >= 2 else None

    def __len__(self) -> int:
        return int(self.timestamps_ns.size)

    def integrals(self, values: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(integral [unit·s], covered [s])`` of one signal on the records, per step."""
        if self._layout is None:
            return np.zeros(len(self)), np.zeros(len(self))
        return _integrals(self._t_s, values, self.gap_tolerance_s, self._layout)

    def mean(self, values: FloatArray) -> tuple[FloatArray, FloatArray]:
        """``(mean over the covered part (NaN where none), covered [s])`` per step."""
        integral, cov = self.integrals(values)
        with np.errstate(invalid="ignore", divide="ignore"):
            integral /= cov
        integral[cov <= 0] = np.nan
        return integral, cov

    def full(self, covered_s: FloatArray) -> BoolArray:
        """Steps fully covered, from a signal's covered time [s]."""
        return np.asarray(covered_s >= self.step_s - _COVER_EPS_S, dtype=bool)


def resample_time_weighted(
    times_ns: IntArray,
    signals: dict[str, FloatArray],
    step_s: float,
    gap_tolerance_s: float,
    edges_ns: IntArray | None = None,
) -> Resampled:
    """Resample irregular records (sorted, unique ``times_ns`` [ns, UTC]) to a uniform grid.

    ``step_s`` [s] is the grid step; ``gap_tolerance_s`` [s] the longest hold bridged. The grid
    spans the records unless ``edges_ns`` is given (:class:`HoldGrid`, signal by signal).
    """
    grid = HoldGrid(times_ns, step_s, gap_tolerance_s, edges_ns)
    means: dict[str, FloatArray] = {}
    covered: dict[str, FloatArray] = {}
    for name, values in signals.items():
        means[name], covered[name] = grid.mean(values)
    return Resampled(timestamps_ns=grid.timestamps_ns, means=means, covered_s=covered, step_s=step_s)


def grid_frame(
    resampled: Resampled, columns: list[str], validity_signals: list[str], state_columns: list[str]
) -> pd.DataFrame:
    """The grid as a frame: UTC ``timestamp``, ``columns`` in order, and ``valid``.

    A step is ``valid`` when every signal in ``validity_signals`` covers it in full. A state
    (``pumpN_online``) is 1 on a step only if it was 1 for the whole step, 0 otherwise
    (including steps it does not cover; those are not valid when the state is a validity signal).
    """
    n = resampled.timestamps_ns.size
    valid = np.ones(n, dtype=bool)
    for name in validity_signals:
        valid &= resampled.full(name)
    data: dict[str, object] = {
        "timestamp": pd.DatetimeIndex(resampled.timestamps_ns.astype("datetime64[ns]")).tz_localize("UTC")
    }
    for name in columns:
        mean = resampled.means[name]
        if name in state_columns:
            whole = resampled.full(name) & (mean >= 1.0 - 1e-9)
            data[name] = whole.astype(np.int8)
        else:
            data[name] = mean
    data["valid"] = valid
    return pd.DataFrame(data)


def steps_touched(
    times_ns: IntArray, mask: BoolArray, edges_ns: IntArray, gap_tolerance_s: float
) -> BoolArray:
    """Grid steps that any held interval of a masked record touches.

    Record ``i`` (where ``mask``) holds from ``times_ns[i]`` to the next record (if that is
    within the tolerance); every step that this interval overlaps is flagged.
    """
    n = edges_ns.size - 1
    out = np.zeros(n, dtype=bool)
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return out
    start = times_ns[idx]
    nxt = np.where(idx + 1 < times_ns.size, times_ns[np.minimum(idx + 1, times_ns.size - 1)], start)
    end = np.where((nxt - start) <= gap_tolerance_s * _NS, nxt, start)
    first = np.searchsorted(edges_ns, start, side="right") - 1
    last = np.searchsorted(edges_ns, np.maximum(end - 1, start), side="right") - 1
    first = np.clip(first, 0, n - 1)
    last = np.clip(last, 0, n - 1)
    span = int((last - first).max()) if idx.size else 0
    for k in range(span + 1):
        step = first + k
        out[step[step <= last]] = True
    return out
