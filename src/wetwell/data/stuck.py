"""A frozen sensor, told apart from a signal resting at a limit: one rule for ingest and service.

A reading is *stuck* when it belongs to a *flat run*: consecutive records that stay within
``tolerance`` of one value — or alternate between two values, the pattern of a sensor whose
last bit flickers — for at least ``min_s`` seconds **and** ``min_records`` records (so the
threshold scales with the step: 30 min is 15 records at 2 min but must still be 5 records
at 1 h). The rule knows the signal:

* **tolerance follows the noise.** ``tolerance = noise_frac × σ``, with σ the robust
  standard deviation of the signal's noise (from second differences, :func:`noise_sigma`). A noisy meter that
  stops moving by less than a tenth of its usual jitter is frozen; a noiseless or quantised
  signal is compared exactly (σ = 0).
* **a declared limit is not a fault.** A run resting at a limit of the instrument or the
  process — the inlet works' cap on the intake, the meter's range end, zero flow with every
  pump off, zero power of a stopped pump — is a true reading (``at_limit``), never stuck.
* **a meter at its limit.** A flat intake while the level and the outflow keep moving is not
  a dead sensor: the station is alive around it, so the meter sits at a range end nobody
  declared. :func:`meter_at_limit` tells those runs apart; the ingest counts them and the
  service keeps the reading valid, reporting ``meter_at_limit``.

There is no exemption for signals that repeat often: whether a signal normally moves is
known from its kind (level, flows, the power of a running pump), not guessed from the share
of repeats, so a sensor frozen for most of a file is still flagged.

:func:`flat_runs` is the one definition; ``wetwell.data.quality`` applies it to whole
records, ``wetwell.service.validate`` to each signal's recent readings.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Scale of the median absolute deviation to a standard deviation for Gaussian noise.
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class StuckRule:
    """Thresholds of :func:`flat_runs` (``scada.stuck`` of the station file sets them)."""

    min_s: float = 1800.0
    """Shortest flat run [s] that is a frozen sensor."""
    min_records: int = 5
    """... and it must span at least this many records (a coarse step needs more than 1)."""
    noise_frac: float = 0.1
    """Values within this fraction of the signal's noise σ count as equal [-]."""

    @classmethod
    def from_station(cls, station: Station, min_s: float | None = None) -> StuckRule:
        cfg = station.scada.stuck
        return cls(
            min_s=cfg.min_s if min_s is None else float(min_s),
            min_records=cfg.min_records,
            noise_frac=cfg.noise_frac,
        )


def noise_sigma(values: FloatArray) -> float:
    """Robust σ of a signal's noise [signal unit], from second differences of its records.

    1.4826 · median |Δ² − median Δ²| / √6 over the finite records: Δ² of white noise has
    variance 6σ², while a smooth motion (a level rising, a daily intake cycle) leaves almost
    nothing in Δ², so a noiseless signal gets σ ≈ 0 and is compared exactly.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size < 4:
        return 0.0
    d2 = np.diff(v, 2)
    return float(MAD_TO_SIGMA * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))


def declared_limits(station: Station, name: str) -> list[float]:
    """Values of signal ``name`` at which a flat reading is true, not a fault.

    ``scada.stuck.limits[name]`` from the station file, and for the intake the inlet works'
    cap (``virtual.intake.max_m3h``: the most the inlet passes, DIGEST §1). Zero flow and
    zero power are conditional limits, applied by the callers (every pump off; the pump off).
    """
    out = [float(x) for x in station.scada.stuck.limits.get(name, [])]
    if name == "inflow_m3h":
        out.append(float(station.virtual.intake.max_m3h))
    return out


def near_limits(values: FloatArray, limits: Sequence[float], tolerance: float) -> BoolArray:
    """True where a value lies within ``tolerance`` (and a relative 1e-9) of a declared limit."""
    v = np.asarray(values, dtype=float)
    hit = np.zeros(v.shape, dtype=bool)
    for lim in limits:
        hit |= np.abs(v - lim) <= tolerance + 1e-9 * max(1.0, abs(lim))
    return hit


def flat_runs(
    times_s: FloatArray,
    values: FloatArray,
    rule: StuckRule,
    tolerance: float | None = None,
    at_limit: BoolArray | None = None,
) -> BoolArray:
    """Records of ``values`` that belong to a flat run long enough to be a frozen sensor.

    ``times_s`` [s] are sorted record times; NaN records are skipped (a frozen sensor stays
    frozen across a missing record). ``tolerance`` [signal unit] defaults to
    ``rule.noise_frac × noise_sigma(values)``. Records where ``at_limit`` is True (a
    declared limit, :func:`near_limits`, or a stopped pump) are never stuck.
    """
    v_all = np.asarray(values, dtype=float)
    mask = np.zeros(v_all.shape, dtype=bool)
    finite = np.isfinite(v_all)
    idx = np.flatnonzero(finite)
    if idx.size < 2:
        return mask
    tol = rule.noise_frac * noise_sigma(v_all) if tolerance is None else float(tolerance)
    all_finite = idx.size == v_all.size
    v = v_all if all_finite else v_all[idx]
    t = np.asarray(times_s, dtype=float)
    t = t if all_finite else t[idx]
    n = v.size
    # Record i continues a run when it repeats record i-1, or record i-2 (two alternating values).
    cont = np.zeros(n, dtype=bool)
    np.less_equal(np.abs(np.diff(v)), tol, out=cont[1:])
    cont[2:] |= np.abs(v[2:] - v[:-2]) <= tol
    # A run: a record that does not continue (record 0 never does), then every record that does.
    starts = np.flatnonzero(~cont)
    del cont
    lengths = np.diff(np.append(starts, n))
    ends = starts + lengths - 1
    long = (lengths >= rule.min_records) & ((t[ends] - t[starts]) >= rule.min_s)
    # Only the runs long enough are checked in full (a noisy signal has ~n runs of 1-2 records).
    starts, lengths = starts[long], lengths[long]
    if starts.size:
        first = np.cumsum(lengths) - lengths  # each run's offset among the candidates' records
        pos = np.arange(int(lengths.sum())) - np.repeat(first, lengths)
        rows = np.repeat(starts, lengths) + pos
        vv = v[rows]
        # A run is really flat: one value, or two interleaved values, within tol.
        lo = np.minimum.reduceat(vv, first)
        hi = np.maximum.reduceat(vv, first)
        flat_one = (hi - lo) <= 2 * tol + 1e-12 * np.maximum(1.0, np.abs(hi))
        even = np.where(pos % 2 == 0, vv, np.nan)
        odd = np.where(pos % 2 == 1, vv, np.nan)
        spread_even = np.fmax.reduceat(even, first) - np.fmin.reduceat(even, first)
        with np.errstate(invalid="ignore"):
            spread_odd = np.fmax.reduceat(odd, first) - np.fmin.reduceat(odd, first)
        spread_odd = np.where(np.isnan(spread_odd), 0.0, spread_odd)
        flat_two = (spread_even <= 2 * tol + 1e-12) & (spread_odd <= 2 * tol + 1e-12)
        stuck_rows = rows[np.repeat(flat_one | flat_two, lengths)]
        mask[stuck_rows if all_finite else idx[stuck_rows]] = True
    if at_limit is not None:
        mask &= ~np.asarray(at_limit, dtype=bool)
    return mask


def meter_at_limit(
    stuck: BoolArray, level_m: FloatArray, outflow_m3h: FloatArray, rule: StuckRule
) -> BoolArray:
    """Of the stuck intake records, those where the level and the outflow keep moving.

    Per run of consecutive stuck records: both the level and the outflow change by more than
    ``rule.noise_frac`` of their own noise σ (and by anything at all) across the run, so the
    station around the meter is alive and the meter reads a range end, not a dead value.
    """
    s = np.asarray(stuck, dtype=bool)
    out = np.zeros(s.shape, dtype=bool)
    if not s.any():
        return out
    edges = np.diff(np.concatenate([[0], s.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    tol_l = rule.noise_frac * noise_sigma(level_m)
    tol_q = rule.noise_frac * noise_sigma(outflow_m3h)
    for a, b in zip(starts, stops, strict=True):
        # The run's first and last records may be live values that fell within the tolerance.
        inner = slice(a + 1, b - 1)
        if moving(level_m[inner], tol_l) and moving(outflow_m3h[inner], tol_q):
            out[a:b] = True
    return out


def moving(values: FloatArray, tolerance: float) -> bool:
    """Whether a stretch of a signal changes by more than ``tolerance`` (≥ 2 finite records)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return bool(v.size >= 2 and np.ptp(v) > tolerance)
