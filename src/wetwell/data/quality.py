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
    idle_report_s: float = 3 * 86400.0
    """A pump that draws no power for this long [s] is reported as possibly out of service."""

    @classmethod
    def from_station(cls, station: Station) -> QualityRules:
        """The rules with the thresholds the station file sets (``scada.spike_z``)."""
        return cls(spike_z=station.scada.spike_z)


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
    zero_offsets: int = 0  # small negative readings clipped to 0 (counted within valid)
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
        peak = float(np.nanmax(level_m[np.isfinite(level_m)]))
        guess = "cm" if peak / 100.0 <= limit else "mm"
        # The factor measured: the typical high value against the middle of the station's range.
        measured = float(np.median(level_m[high])) / (
            0.5 * (station.levels.band_low_m + station.levels.alarm_m)
        )
        raise DataError(
            f"level_m has {high.size} values above {limit:g} m (max {peak:.1f}) in "
            f"{source.where(positions[high])}, about {measured:.3g} x the station's operating levels; "
            f"is the column in {guess}? set scada.columns.level_m.unit: {guess}"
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
            all_off = powers[0] == 0.0
            for p in powers[1:]:
                all_off &= p == 0.0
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
    rules: QualityRules | None = None,
    in_place: bool = False,
) -> tuple[dict[str, FloatArray], dict[str, SignalQuality]]:
    """Mask bad records of each signal (NaN) and count them by reason.

    ``times_s`` are sorted record times [s]; ``values`` canonical signals on those records.
    Returns the cleaned signals and a :class:`SignalQuality` per signal (in the order of
    ``values``). ``rules``: default :meth:`QualityRules.from_station`. ``in_place``: mask
    ``values`` themselves (no copy; a large export).
    """
    rules = QualityRules.from_station(station) if rules is None else rules
    ranges = physical_ranges(station, rules)
    cleaned: dict[str, FloatArray] = {}
    report: dict[str, SignalQuality] = {}
    # The stuck rule reads other signals as recorded: the intake's meter check the level and
    # the outflow, the outflow's "every pump off" the powers. Masking the intake first, then
    # the level and flows, then the pumps, keeps those reads unmasked when masking in place.
    first = [k for k in ("inflow_m3h", "level_m", "outflow_m3h") if k in values]
    for name in first + [k for k in values if k not in first]:
        raw = values[name]
        kind = signal_kind(name)
        low, high = ranges[name]
        column, unit = sources[name]
        q = SignalQuality(
            source_column=column, unit=unit, records=int(raw.size), range_low=low, range_high=high
        )
        v = raw if in_place else raw.copy()
        bad_text = unparsable.get(name, np.zeros(v.shape, dtype=bool))
        empty = np.isnan(v) & ~bad_text
        q.missing = int(empty.sum())
        q.unparsable = int(bad_text.sum())
        finite = ~np.isnan(v)  # ±inf (an "inf" cell, 1e309) is a value, out of any range
        outside = finite & ((v < low) | (v > high) | ~np.isfinite(v))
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
    return {k: cleaned[k] for k in values}, {k: report[k] for k in values}


def clip_zero_offsets(values: dict[str, FloatArray], station: Station, offset_frac: float) -> dict[str, int]:
    """Clip small negative readings of flows, powers and frequencies to 0, in place.

    A meter reads −0.03 m³/h and a stopped drive −0.02 Hz instead of 0 (a zero offset); a
    reading in ``[−offset_frac × scale, 0)`` is such an offset, and counted per signal. The
    scale: for flows the smallest pump's best-efficiency flow [m³/h], for a pump's power its
    rated power [kW], for its frequency the drive's maximum [Hz]. Larger negative values
    stay, and the range check counts them out of range.
    """
    scale: dict[str, float] = {}
    flow_scale = min(p.efficiency.bep_flow_m3s for p in station.pumps) * 3600.0
    for i, pump in enumerate(station.pumps):
        power, freq, _ = station.pump_columns(i)
        scale[power] = pump.rated_power_kw
        scale[freq] = pump.drive.max_freq_hz
    counts: dict[str, int] = {}
    for name, v in values.items():
        kind = signal_kind(name)
        if kind not in ("flow", "power", "frequency"):
            continue
        low_tol = -offset_frac * (flow_scale if kind == "flow" else scale[name])
        small = (v < 0.0) & (v >= low_tol)
        counts[name] = int(small.sum())
        v[small] = 0.0
    return counts


def pumps_out_of_service(
    times_s: FloatArray, power: dict[str, FloatArray], station: Station, rules: QualityRules = QualityRules()
) -> list[dict[str, object]]:
    """Pumps that drew no power for the whole export, or for a stretch of ``idle_report_s`` or more.

    ``times_s`` sorted record times [s]; ``power`` the cleaned signals (``pumpN_power_kw``).
    Each finding: pump name, ``whole_export``, and the longest idle stretch [s from the first
    record, duration]. A pump marked ``available: false`` is reported too, so the report shows
    whether the record agrees with the station file.
    """
    out: list[dict[str, object]] = []
    for i, pump in enumerate(station.pumps):
        p = power.get(station.pump_columns(i)[0])
        if p is None:
            continue
        known = ~np.isnan(p)
        if not known.any():
            continue
        running = np.flatnonzero(known & (p > 0))
        if running.size == 0:
            out.append(
                {
                    "pump": pump.name,
                    "whole_export": True,
                    "idle_s": float(times_s[-1] - times_s[0]),
                    "idle_from_s": 0.0,
                    "marked_unavailable": not pump.available,
                }
            )
            continue
        # Idle stretches: time between consecutive running records (and the two ends).
        edges = np.concatenate([[times_s[0]], times_s[running], [times_s[-1]]])
        gaps = np.diff(edges)
        k = int(np.argmax(gaps))
        if gaps[k] >= rules.idle_report_s:
            out.append(
                {
                    "pump": pump.name,
                    "whole_export": False,
                    "idle_s": float(gaps[k]),
                    "idle_from_s": float(edges[k] - times_s[0]),
                    "marked_unavailable": not pump.available,
                }
            )
    return out


#: Factors a unit mix-up produces, and what each would mean (DIGEST-independent; FIELD facts).
UNIT_FACTORS: dict[float, str] = {
    3.6: "flows in l/s read as m3/h (set their unit: l/s)",
    1 / 3.6: "flows in m3/h read as l/s (set their unit: m3/h)",
    10.0: "the level in dm read as m, or the tank area 10x too large",
    0.1: "the level in m read as dm, or the tank area 10x too small",
    100.0: "the level in cm read as m (set scada.columns.level_m.unit: cm)",
    0.01: "the level in m read as cm",
    1000.0: "the level in mm read as m, or flows in thousands of m3/h",
    0.001: "flows 1000x too large (l/h read as m3/h, or a thousands separator read as a decimal mark)",
}


def tank_volume_m3(station: Station, level_m: FloatArray) -> FloatArray:
    """Stored volume [m³] at ``level_m`` from the station's plan area or level→volume table."""
    t = station.tank
    if t.plan_area_m2 is not None:
        return np.asarray(level_m, dtype=float) * t.plan_area_m2
    assert t.level_m is not None and t.volume_m3 is not None
    return np.interp(level_m, t.level_m, t.volume_m3)


def mass_balance(
    grid_level_m: FloatArray,
    grid_inflow_m3h: FloatArray,
    grid_outflow_m3h: FloatArray,
    valid: BoolArray,
    step_s: float,
    station: Station,
    tolerance: float = 0.15,
    min_pairs: int = 50,
) -> dict[str, object]:
    """Check level change × tank against inflow − outflow over the valid grid steps.

    Two ratios, each compared with the factors of :data:`UNIT_FACTORS`:

    * ``inflow_vs_outflow``: inflow volume / (outflow volume + stored change) over the valid
      stretches — 1 when both flows are in one unit;
    * ``storage_vs_net``: the least-squares slope of the change in stored volume between
      consecutive step means on the net inflow volume between them [m³/m³] — 1 when level,
      table and flows agree. Steps above the alarm level (bypass) are left out.

    Returns the ratios, the pairs used, and ``factor``/``meaning`` when a ratio lies within
    ``tolerance`` (relative) of a unit factor; ``checked`` False when too few pairs.
    """
    ok = valid & np.isfinite(grid_level_m) & np.isfinite(grid_inflow_m3h) & np.isfinite(grid_outflow_m3h)
    ok &= grid_level_m <= station.levels.alarm_m
    pair = ok[:-1] & ok[1:]
    out: dict[str, object] = {"checked": False, "pairs": int(pair.sum())}
    if pair.sum() < min_pairs:
        out["reason"] = f"fewer than {min_pairs} consecutive valid steps with level, inflow and outflow"
        return out
    volume = tank_volume_m3(station, np.where(ok, grid_level_m, 0.0))
    net = np.where(ok, grid_inflow_m3h - grid_outflow_m3h, 0.0)
    # Step means sit mid-step: between two means the water of half of each step flowed.
    p_net = np.where(pair, 0.5 * (net[:-1] + net[1:]) * step_s / 3600.0, 0.0)
    # Over windows of about an hour the level moves well beyond its noise, and a controlled
    # level (net inflow near 0 each step) still shows the balance. Windows lie inside a stretch.
    w = max(1, int(round(3600.0 / step_s)))
    c_net = np.concatenate([[0.0], np.cumsum(p_net)])
    c_bad = np.concatenate([[0], np.cumsum(~pair)])
    start = np.arange(0, pair.size - w + 1, w)
    inside = (c_bad[start + w] - c_bad[start]) == 0
    start = start[inside]
    if start.size < 8:
        start = np.flatnonzero(pair)
        w = 1
    d_storage = volume[start + w] - volume[start]
    d_net = c_net[start + w] - c_net[start]
    out["windows"] = int(start.size)
    out["window_steps"] = w
    inflow_v = float((0.5 * (grid_inflow_m3h[:-1] + grid_inflow_m3h[1:]))[pair].sum() * step_s / 3600.0)
    outflow_v = float((0.5 * (grid_outflow_m3h[:-1] + grid_outflow_m3h[1:]))[pair].sum() * step_s / 3600.0)
    io = (
        inflow_v / (outflow_v + float(d_storage.sum()))
        if outflow_v + float(d_storage.sum()) > 0
        else float("nan")
    )
    denom = float(np.dot(d_net, d_net))
    slope = float(np.dot(d_net, d_storage) / denom) if denom > 0 else float("nan")
    resid = d_storage - slope * d_net
    total = float(np.dot(d_storage - d_storage.mean(), d_storage - d_storage.mean()))
    r2 = 1.0 - float(np.dot(resid, resid)) / total if total > 0 else float("nan")
    out.update({"checked": True, "inflow_vs_outflow": io, "storage_vs_net": slope, "storage_r2": r2})
    for name, ratio in (("inflow_vs_outflow", io), ("storage_vs_net", slope)):
        if not np.isfinite(ratio) or ratio <= 0:
            continue
        if name == "storage_vs_net" and not r2 >= 0.5:
            continue  # the flows do not explain the level changes: no factor to claim
        for factor, meaning in UNIT_FACTORS.items():
            if abs(np.log(ratio / factor)) < np.log1p(tolerance):
                if name == "inflow_vs_outflow":
                    meaning = (
                        "inflow and outflow are in different units (l/s against m3/h gives 3.6), or one "
                        "of them is 10 or 1000 times off"
                    )
                out.update({"factor": factor, "ratio": name, "meaning": meaning})
                return out
    return out
