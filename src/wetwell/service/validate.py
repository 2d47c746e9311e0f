"""Validation of live readings: missing, NaN, out of range, stale, implausible rate, stuck.

:class:`ReadingValidator` keeps, per signal, the last valid value and when the current value
first appeared; each step it turns raw readings into canonical values, flags the invalid
ones with a reason, and substitutes the last valid value for them (the *held* value the
fallback controller then works with). Times are wall-clock seconds; ``speedup`` converts
them to station seconds for an accelerated virtual station (1 on a real plant).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from wetwell.service.tags import TagMap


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
    same_value: float | None = None
    same_since_s: float | None = None


class ReadingValidator:
    """Stateful validation of every read tag of a :class:`TagMap`."""

    def __init__(self, tagmap: TagMap, speedup: float = 1.0) -> None:
        if speedup <= 0:
            raise ValueError(f"speedup must be positive, got {speedup}")
        self.tagmap = tagmap
        self.speedup = float(speedup)
        self._tracks: dict[str, _Track] = {name: _Track() for name in tagmap.reads}

    def validate(self, raw: dict[str, RawReading], now_s: float) -> dict[str, Reading]:
        """Validate one step of readings taken at wall time ``now_s`` [s, Unix]."""
        return {name: self._one(name, raw.get(name), now_s) for name in self.tagmap.reads}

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

        # Stuck: the exact same value for too long (tracked on every fresh reading).
        if track.same_value is None or value != track.same_value:
            track.same_value, track.same_since_s = value, t
        elif tag.stuck_after_s is not None and track.same_since_s is not None:
            same_s = (t - track.same_since_s) * self.speedup
            if same_s >= tag.stuck_after_s:
                return bad(f"stuck:{same_s:.0f}s>={tag.stuck_after_s:g}s", value)

        if (
            tag.max_rate_per_s is not None
            and track.last_valid is not None
            and track.last_valid_time_s is not None
        ):
            dt_s = (t - track.last_valid_time_s) * self.speedup
            rate = abs(value - track.last_valid) / dt_s if dt_s > 0 else 0.0
            if dt_s > 0 and rate > tag.max_rate_per_s:
                return bad(f"rate:{rate:.4g}/s>{tag.max_rate_per_s:g}/s", value)

        track.last_valid, track.last_valid_time_s = value, t
        return Reading(name, value, True, "", value)
