"""Validation of live readings: missing, NaN, out of range, stale, stuck, implausible rate.

:class:`ReadingValidator` keeps, per signal, the last valid value and when the current value
first appeared; each step it turns raw readings into canonical values, flags the invalid
ones with a reason, and substitutes the last valid value for them (the *held* value the
fallback controller then works with). Times are wall-clock seconds; ``speedup`` converts
them to station seconds for an accelerated virtual station (1 on a real plant).

*Stuck* is the ingest's rule (:func:`wetwell.data.stuck.flat_runs`, one definition), applied to
each signal's recent fresh readings with the tag's ``stuck_after_s`` as the shortest run: a
reading at a declared limit (the tag's range ends, the station's ``scada.stuck.limits``, the
intake cap, zero power of a stopped pump, zero outflow with every pump off) is never stuck,
the tolerance follows the signal's noise, and a flat intake while the level and the outflow
keep moving stays valid with the note ``meter_at_limit`` (the meter sits at a range end).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wetwell.config import Station
from wetwell.data.stuck import StuckRule, declared_limits, flat_runs, moving, near_limits, noise_sigma
from wetwell.service.tags import TagMap

#: Fresh readings kept per signal for the stuck rule (its noise estimate and its runs).
_BUFFER = 360


@dataclass(frozen=True)
class RawReading:
    """One value as the SCADA returned it: raw value, source time [s, Unix], status good?"""

    value: Any
    source_time_s: float | None
    good: bool = True


@dataclass(frozen=True)
class Reading:
    """A validated reading in canonical units; ``value`` is the held substitute when invalid."""

    name: str
    value: float
    valid: bool
    reason: str = ""
    raw: float | None = None


@dataclass
class _Track:
    last_valid: float | None = None
    last_valid_time_s: float | None = None
    times_s: deque[float] = field(default_factory=lambda: deque(maxlen=_BUFFER))
    values: deque[float] = field(default_factory=lambda: deque(maxlen=_BUFFER))

    def add(self, t_station_s: float, value: float) -> None:
        """Record a fresh reading (a repeated read of the same sample is not a new record)."""
        if self.times_s and t_station_s <= self.times_s[-1]:
            self.values[-1] = value
            return
        self.times_s.append(t_station_s)
        self.values.append(value)

    def since(self, t_station_s: float) -> np.ndarray:
        t = np.fromiter(self.times_s, dtype=float)
        return np.fromiter(self.values, dtype=float)[t >= t_station_s]


class ReadingValidator:
    """Stateful validation of every read tag of a :class:`TagMap`.

    ``station`` gives the stuck rule's thresholds and declared limits (``scada.stuck``);
    without it the defaults and the tag ranges alone apply.
    """

    def __init__(self, tagmap: TagMap, speedup: float = 1.0, station: Station | None = None) -> None:
        if speedup <= 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.tagmap = tagmap
        self.speedup = float(speedup)
        self.station = station
        self._tracks: dict[str, _Track] = {name: _Track() for name in tagmap.reads}
        self._limits = {
            name: [x for x in (tag.min, tag.max) if x is not None]
            + (
                declared_limits(station, name)
                if station is not None and name in station.canonical_columns
                else []
            )
            for name, tag in tagmap.reads.items()
        }

    def _rule(self, min_s: float) -> StuckRule:
        if self.station is None:
            return StuckRule(min_s=min_s)
        return StuckRule.from_station(self.station, min_s=min_s)

    def validate(self, raw: dict[str, RawReading], now_s: float) -> dict[str, Reading]:
        """Validate one step of readings taken at wall time ``now_s`` [s, Unix]."""
        first = {name: self._one(name, raw.get(name), now_s) for name in self.tagmap.reads}
        return {name: self._stuck_and_rate(name, r, first) for name, r in first.items()}

    def _pumps_off(self, first: dict[str, Reading]) -> bool:
        if self.station is None:
            return False
        names = [self.station.pump_columns(i)[0] for i in range(self.station.n_pumps)]
        return all(n in first and first[n].valid and first[n].value == 0.0 for n in names)

    def _stuck_and_rate(self, name: str, r: Reading, first: dict[str, Reading]) -> Reading:
        """The stuck rule on the signal's recent readings, then the rate check."""
        if not r.valid:
            return r
        tag = self.tagmap.reads[name]
        track = self._tracks[name]
        value = r.value
        note = ""
        if tag.stuck_after_s is not None and len(track.values) >= 2:
            rule = self._rule(tag.stuck_after_s)
            t = np.fromiter(track.times_s, dtype=float)
            v = np.fromiter(track.values, dtype=float)
            tol = rule.noise_frac * noise_sigma(v)
            limit = near_limits(v, self._limits[name], tol)
            if name.endswith("_kw"):
                limit |= v == 0.0  # a stopped pump
            if name == "outflow_m3h" and self._pumps_off(first):
                limit[-1] |= abs(v[-1]) <= tol
            flat = flat_runs(t, v, rule, tol)
            if flat[-1] and not limit[-1]:
                run_start = _run_start(flat)
                same_s = t[-1] - t[run_start]
                if name == "inflow_m3h" and self._station_moving(t[run_start], rule):
                    note = f"meter_at_limit:{value:.6g} for {same_s:.0f}s"
                else:
                    return Reading(
                        name, self._held(track), False, f"stuck:{same_s:.0f}s>={tag.stuck_after_s:g}s", value
                    )
        t_now = track.times_s[-1] if track.times_s else None
        if (
            tag.max_rate_per_s is not None
            and track.last_valid is not None
            and track.last_valid_time_s is not None
            and t_now is not None
        ):
            dt_s = t_now - track.last_valid_time_s
            rate = abs(value - track.last_valid) / dt_s if dt_s > 0 else 0.0
            if dt_s > 0 and rate > tag.max_rate_per_s:
                return Reading(
                    name, self._held(track), False, f"rate:{rate:.4g}/s>{tag.max_rate_per_s:g}/s", value
                )
        track.last_valid, track.last_valid_time_s = value, t_now
        return Reading(name, value, True, note, value)

    def _station_moving(self, since_s: float, rule: StuckRule) -> bool:
        """The level and the outflow both moved since ``since_s`` (a meter at its limit, not a dead RTU)."""
        out = []
        for other in ("level_m", "outflow_m3h"):
            if other not in self._tracks:
                return False
            track = self._tracks[other]
            tol = rule.noise_frac * noise_sigma(np.fromiter(track.values, dtype=float))
            out.append(moving(track.since(since_s), tol))
        return all(out)

    @staticmethod
    def _held(track: _Track) -> float:
        return track.last_valid if track.last_valid is not None else float("nan")

    def _one(self, name: str, raw: RawReading | None, now_s: float) -> Reading:
        tag = self.tagmap.reads[name]
        track = self._tracks[name]
        held = track.last_valid if track.last_valid is not None else float("nan")

        def bad(reason: str, value: float | None = None) -> Reading:
            return Reading(name, held, False, reason, value)

        if raw is None or not raw.good or raw.value is None:
            return bad("missing")
        value = self.tagmap.to_canonical(name, raw.value)
        if not math.isfinite(value):
            return bad("nan")
        if tag.min is not None and value < tag.min:
            return bad(f"out_of_range:{value:.6g}<{tag.min:g}", value)
        if tag.max is not None and value > tag.max:
            return bad(f"out_of_range:{value:.6g}>{tag.max:g}", value)
        stale_after_s = tag.stale_after_s or self.tagmap.stale_after_s
        t = raw.source_time_s if raw.source_time_s is not None else now_s
        age_s = (now_s - t) * self.speedup
        if age_s > stale_after_s:
            return bad(f"stale:{age_s:.0f}s>{stale_after_s:g}s", value)

        track.add(t * self.speedup, value)
        return Reading(name, value, True, "", value)


def _run_start(flat: np.ndarray) -> int:
    """Index where the run of True ending at the last element begins."""
    off = np.flatnonzero(~flat)
    return int(off[-1] + 1) if off.size else 0
