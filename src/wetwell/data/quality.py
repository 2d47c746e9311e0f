"""Data quality of SCADA signals: physical range, flat-lined sensors, spikes.

Every record of every signal ends in exactly one class, counted in the report:

``missing``      the cell was empty
``unparsable``   the cell held text that is not a value (``"Comm Fail"``)
``out_of_range`` outside the physical range of the station (negative flows, a level above the
                 overflow plus a margin, power above 1.2 × rated, a state that is not 0/1)
``stuck``        a frozen sensor in a signal that normally moves (level, flows, the power of a
                 running pump): a flat run by the one rule of :mod:`wetwell.data.stuck`
                 (``scada.stuck`` of the station file), never at a declared limit
``spike``        a jump out and straight back, both steps ``spike_z`` robust standard
                 deviations (MAD of the rate of change) away from the typical rate
``valid``        the rest

Not a class but counted beside them: ``at_limit``, the records of flat runs that rest at a
declared limit (the intake cap, zero flow with every pump off, a stopped pump) or of an
intake meter at its limit while the level and the outflow move; they stay valid.

Masked records become NaN; resampling then holds the previous valid value across them as
long as the hole is shorter than the gap tolerance (``wetwell.data.resample``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.data.columns import signal_kind
from wetwell.data.source import Source
from wetwell.data.stuck import StuckRule, declared_limits, flat_runs, meter_at_limit, near_limits, noise_sigma
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Scale of the median absolute deviation to a standard deviation for Gaussian noise.
MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class QualityRules:
    """Thresholds of the quality checks (defaults are ours; the paper gives none)."""

    spike_z: float = 8.0
    """Robust z-score of the rate of change, into and out of a record, that makes it a spike."""
    level_margin_frac: float = 0.25
    """Level range is 0 … overflow_m × (1 + margin) [m]."""
    flow_capacity_multiple: float = 2.0
    """Flow range is 0 … this × the summed run-out flow of all pumps [m³/h]."""
    power_max_frac: float = 1.2
    """Power range is 0 … this × rated power of the pump [kW]."""
    freq_max_frac: float = 1.1
    """Frequency range is 0 … this × max_freq_hz of the drive [Hz]."""
    level_unit_multiple: float = 3.0
    """Level values above this × overflow_m mean the column is in another unit (cm)."""


@dataclass
class SignalQuality:
    """Counts of one signal's records by class; the classes partition ``records``."""

    source_column: str | None
    unit: str
    records: int
    missing: int = 0
    unparsable: int = 0
    out_of_range: int = 0
    stuck: int = 0
    spikes: int = 0
    valid: int = 0
    at_limit: int = 0
    """Records of flat runs at a declared limit or of a meter at its limit (valid, not a class)."""
    range_low: float = 0.0
    range_high: float = 0.0
    note: str = ""

    def to_dict(self) -> dict[str, object]:
        return asdict(self)


def pump_runout_m3h(station: Station) -> FloatArray:
    """Flow of each pump at rated speed against zero head [m³/h]: the most it can ever move."""
    out = []
    for pump in station.pumps:
        h0, k = pump.curve.coefficients
        out.append(np.sqrt(h0 / k) * 3600.0)
    return np.array(out)


def physical_ranges(station: Station, rules: QualityRules = QualityRules()) -> dict[str, tuple[float, float]]:
    """Plausible ``(low, high)`` of each canonical signal of ``station`` [its unit]."""
    flow_high = rules.flow_capacity_multiple * float(pump_runout_m3h(station).sum())
    ranges = {
        "level_m": (0.0, station.levels.overflow_m * (1.0 + rules.level_margin_frac)),
        "inflow_m3h": (0.0, flow_high),
        "outflow_m3h": (0.0, flow_high),
    }
    for i, pump in enumerate(station.pumps):
        power, freq, online = station.pump_columns(i)
        ranges[power] = (0.0, rules.power_max_frac * pump.rated_power_kw)
        ranges[freq] = (0.0, rules.freq_max_frac * pump.drive.max_freq_hz)
        ranges[online] = (0.0, 1.0)
    return ranges


def check_level_unit(
    level_m: FloatArray,
    positions: npt.NDArray[np.int64],
    station: Station,
    source: Source,
    unit: str,
    rules: QualityRules = QualityRules(),
) -> None:
    """Stop when the level column is evidently in another unit than the map says.

    ``positions`` are the file positions of the records (for the message). A few equal
    sentinel values (9999) are left to the range check; many different values far above the
    overflow level are a unit error.
    """
    limit = rules.level_unit_multiple * station.levels.overflow_m
    high = np.flatnonzero(level_m > limit)
    if high.size >= 3 and np.unique(level_m[high]).size >= 3:
        peak = float(np.nanmax(level_m))
        guess = "cm" if peak / 100.0 <= limit else "mm"
        raise DataError(
            f"level_m has {high.size} values above {limit:g} m (max {peak:.1f}) in "
            f"{source.where(positions[high])}; is the column in {guess}? "
            f"set scada.columns.level_m.unit: {guess}"
        )
    finite = level_m[np.isfinite(level_m)]
    if unit.lower() != "m" and finite.size > 0 and float(finite.max()) < station.levels.overflow_m / 20.0:
        raise DataError(
            f"level_m never exceeds {float(finite.max()):.3f} m after converting from {unit} in {source.name}; "
            f"is the column in m? set scada.columns.level_m.unit: m"
        )


def spike_mask(times_s: FloatArray, values: FloatArray, z: float) -> BoolArray:
    """Single records that jump away and straight back.

    The rate of change between consecutive finite records is scored robustly,
    ``(r - median) / (1.4826 · MAD)``; a record is a spike when the rates into and out of it
    both score above ``z`` with opposite signs and the next record returns at least half-way.
    """
    mask = np.zeros(values.shape, dtype=bool)
    idx = np.flatnonzero(np.isfinite(values))
    if idx.size < 3:
        return mask
    v = values[idx]
    dv = np.diff(v)
    rate = dv / np.diff(times_s[idx])
    med = np.median(rate)
    scale = MAD_TO_SIGMA * np.median(np.abs(rate - med))
    if scale == 0.0:
        scale = 1.2533 * float(np.mean(np.abs(rate - med)))  # mean abs deviation → sigma
    if scale == 0.0:
        return mask
    score = (rate - med) / scale
    into, out = score[:-1], score[1:]
    back = np.abs(v[2:] - v[:-2]) < 0.5 * np.abs(dv[:-1])
    spike = (np.abs(into) > z) & (np.abs(out) > z) & (np.sign(into) != np.sign(out)) & back
    mask[idx[1:-1]] = spike
    return mask


def _stuck(
    name: str, times_s: FloatArray, v: FloatArray, raw: dict[str, FloatArray], station: Station
) -> tuple[BoolArray, BoolArray]:
    """(stuck, at_limit) records of one signal by the shared rule (module docstring)."""
    rule = StuckRule.from_station(station)
    tol = rule.noise_frac * noise_sigma(v)
    limit = near_limits(v, declared_limits(station, name), tol)
    kind = signal_kind(name)
    if kind == "power":
        limit |= v == 0.0  # a stopped pump
    if name == "outflow_m3h":
        powers = [
            raw[station.pump_columns(i)[0]]
            for i in range(station.n_pumps)
            if station.pump_columns(i)[0] in raw
        ]
        if powers:
            all_off = np.all(np.stack(powers) == 0.0, axis=0)
            limit |= near_limits(v, [0.0], tol) & all_off
    flat = flat_runs(times_s, v, rule, tol)
    stuck = flat & ~limit
    if name == "inflow_m3h" and "level_m" in raw and "outflow_m3h" in raw:
        meter = meter_at_limit(stuck, raw["level_m"], raw["outflow_m3h"], rule)
        stuck &= ~meter
    return stuck, flat & ~stuck


def quality_mask(
    times_s: FloatArray,
    values: dict[str, FloatArray],
    unparsable: dict[str, BoolArray],
    sources: dict[str, tuple[str | None, str]],
    station: Station,
    rules: QualityRules = QualityRules(),
) -> tuple[dict[str, FloatArray], dict[str, SignalQuality]]:
    """Mask bad records of each signal (NaN) and count them by reason.

    ``times_s`` are sorted record times [s]; ``values`` canonical signals on those records.
    Returns the cleaned signals and a :class:`SignalQuality` per signal.
    """
    ranges = physical_ranges(station, rules)
    cleaned: dict[str, FloatArray] = {}
    report: dict[str, SignalQuality] = {}
    for name, raw in values.items():
        kind = signal_kind(name)
        low, high = ranges[name]
        column, unit = sources[name]
        q = SignalQuality(
            source_column=column, unit=unit, records=int(raw.size), range_low=low, range_high=high
        )
        v = raw.copy()
        bad_text = unparsable.get(name, np.zeros(v.shape, dtype=bool))
        empty = np.isnan(v) & ~bad_text
        q.missing = int(empty.sum())
        q.unparsable = int(bad_text.sum())
        finite = np.isfinite(v)
        outside = finite & ((v < low) | (v > high))
        if kind == "state":
            outside |= finite & (v != 0.0) & (v != 1.0)
        q.out_of_range = int(outside.sum())
        v[outside] = np.nan
        if kind in ("level", "flow", "power"):
            stuck, at_limit = _stuck(name, times_s, v, values, station)
            q.stuck = int(stuck.sum())
            q.at_limit = int(at_limit.sum())
            v[stuck] = np.nan
        if kind in ("level", "flow"):
            spikes = spike_mask(times_s, v, rules.spike_z)
            q.spikes = int(spikes.sum())
            v[spikes] = np.nan
        q.valid = int(np.isfinite(v).sum())
        assert q.missing + q.unparsable + q.out_of_range + q.stuck + q.spikes + q.valid == q.records
        cleaned[name] = v
        report[name] = q
    return cleaned, report
