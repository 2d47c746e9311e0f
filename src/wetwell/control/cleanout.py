"""When a clean-out must happen: on an episode's control grid, one schedule for the constrained
optimum's DP, its controller and the KPIs' count of clean-outs missed (:class:`CleanoutSchedule`);
in a closed loop, the rules' own reckoning of when one is due and done (:class:`CleanoutClock`),
for the rules, the supervisor (which reads its fallback rules') and MPC, and how many steps of the
window are left (:meth:`CleanoutClock.steps_left`, read off the schedule: MPC's latest start).

The station file's ``cleanout:`` asks for the level to reach ``level_m`` (within
``tolerance_m``, :func:`wetwell.alarm.cleaned`) at least once every ``every_h`` hours, inside
``window_h`` (local hours of the tariff's time zone, else UTC, as the rules read it) if given.
A timer of hours since the last clean-out would multiply a DP's state by ``every_h × 3600 /
step_s`` (720 for a daily clean-out at 2 min); the schedule instead cuts the episode into
*blocks* and asks for a clean-out in at least one of every ``m`` blocks in a row, which needs
a DP state of only ``m + 1`` values:

| station file | blocks | m | what it guarantees |
|---|---|---|---|
| ``window_h: [a, b]`` | each local day's window: the records whose local time lies in ``[a, b)`` | ⌊``every_h`` / 24⌋ | a clean-out in at least one of every ``m`` windows (every window for a daily clean-out) |
| no window | ``B = ⌊every_h × 3600 / (step_s × blocks)⌋`` records each, from the episode's start (``blocks`` = 2 by default) | ``blocks − 1`` | two clean-outs (or the start and the first) at most ``blocks × B − 1`` steps apart: less than ``every_h``, for any ``every_h`` (a multiple of a day or not) |

Without a window the schedule is a sufficient condition for "at least once per ``every_h``"
(the gaps the KPIs measure), not a necessary one: with ``blocks = 2`` a clean-out must come in
every half-period, so a schedule may clean up to twice as often as the period strictly needs;
more blocks loosen it at ``blocks`` DP states. With a window the rule is exact for a daily
clean-out (every window) and, for ``every_h`` of 36 or 47 h, reads ⌊every_h / 24⌋ = 1: every
window.

The episode's edges: nothing is known before the start, so the start counts as a clean-out
(the KPIs' gap rule measures from it too), and a window cut by the start or the end of the
episode is not required. States: ``0`` — reached in the current block; ``k ≥ 1`` — not yet,
with ``k − 1`` blocks in a row before it without one. A block that ends in state ``m`` is a
clean-out missed (counted, and the count starts again).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.alarm import cleaned
from wetwell.config import Station
from wetwell.control.base import Observation

BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]


def cleanout_timezone(station: Station) -> str:
    """The time zone a clean-out window is read in: the tariff's, else UTC (as the rules read it)."""
    return station.tariff.timezone if station.tariff is not None else "UTC"


def window_steps(station: Station) -> int:
    """The most control steps a clean-out window of the station lasts [steps]: its length, plus
    an hour for a local day that DST lengthens, rounded up; 0 without a window. The prices an
    observation must carry beyond a plan's for MPC to see a whole window from its opening."""
    c = station.cleanout
    if c is None or c.window_h is None:
        return 0
    a, b = c.window_h
    return math.ceil((((b - a) % 24.0) + 1.0) * 3600.0 / station.step_s - 1e-9)


def in_window(window_h: tuple[float, float], times_utc: pd.DatetimeIndex, timezone: str) -> BoolArray:
    """True where the local time [h of the day] of each instant lies in ``[a, b)``; ``a > b`` wraps
    past midnight. Local time follows the zone's DST (``times_utc`` naive means UTC)."""
    t = times_utc if times_utc.tz is not None else times_utc.tz_localize("UTC")
    local = t.tz_convert(timezone)
    hour = np.asarray(local.hour + local.minute / 60.0 + local.second / 3600.0, dtype=float)
    a, b = window_h
    return np.asarray((hour >= a) & (hour < b) if a < b else (hour >= a) | (hour < b))


@dataclass(frozen=True)
class CleanoutSchedule:
    """An episode's clean-out schedule (module docstring), per control step ``t`` = 0 … N − 1.

    ``counts[t]``: the end-of-step level of step ``t`` (record ``t + 1``) counts towards the
    block it lies in; ``block_end[t]``: step ``t`` closes a block that must hold a clean-out;
    ``every_blocks`` (m): a clean-out in at least one of every m such blocks in a row;
    ``start_state``: the state before step 0.
    """

    counts: BoolArray
    block_end: BoolArray
    every_blocks: int
    start_state: int

    @property
    def n_states(self) -> int:
        """States of the DP: reached in this block, or not yet with 0 … m − 1 blocks missed before."""
        return self.every_blocks + 1

    @classmethod
    def of(
        cls, station: Station, n_steps: int, start_utc: pd.Timestamp | None = None, blocks: int = 2
    ) -> CleanoutSchedule:
        """The schedule of the station's ``cleanout:`` over ``n_steps`` steps of ``station.step_s``
        from ``start_utc`` (the start of step 0; needed with a ``window_h``)."""
        c = station.cleanout
        if c is None:
            raise ValueError(
                f"station {station.name!r} has no cleanout: section; there is no schedule to keep"
            )
        dt_s = station.step_s
        if c.window_h is not None:
            if start_utc is None:
                raise ValueError(
                    f"cleanout.window_h = {list(c.window_h)} is in local time: the schedule needs the episode's "
                    "start (start_utc)"
                )
            start = pd.Timestamp(start_utc)
            start = start.tz_localize("UTC") if start.tzinfo is None else start
            times = start + pd.to_timedelta(np.arange(n_steps + 1) * dt_s, unit="s")
            inside = in_window(c.window_h, pd.DatetimeIndex(times), cleanout_timezone(station))
            counts = inside[1:].copy()
            closes = inside[1:] & ~np.r_[inside[2:], False]
            closes[-1:] = False  # a window cut by the episode's end is not required
            return cls(counts, closes, max(int(c.every_h // 24), 1), 0 if inside[0] else 1)
        if blocks < 2:
            raise ValueError(f"blocks must be at least 2 (one state per block missed in a row), got {blocks}")
        period = c.every_h * 3600.0 / dt_s  # [steps]
        size = max(math.floor(period / blocks + 1e-9), 1)
        record = np.arange(1, n_steps + 1)
        closes = ((record + 1) % size == 0) & (record < n_steps)  # the last record of a block, not the end's
        return cls(np.ones(n_steps, dtype=bool), closes, blocks - 1, 0)

    def step(self, t: int, state: npt.ArrayLike, reached: npt.ArrayLike) -> tuple[IntArray, BoolArray]:
        """The state after step ``t`` from ``state`` (any shape) where the end-of-step level
        ``reached`` the clean-out level, and where a block closed without a clean-out (missed)."""
        s = np.where(
            np.asarray(reached, dtype=bool) & bool(self.counts[t]), 0, np.asarray(state, dtype=np.int64)
        )
        if not self.block_end[t]:
            return s.astype(np.int64), np.zeros(s.shape, dtype=bool)
        nxt = s + 1
        missed = nxt > self.every_blocks
        return np.where(missed, 1, nxt).astype(np.int64), missed

    def reachable(self) -> list[tuple[int, ...]]:
        """Per record 0 … N, the states the schedule can be in there (the DP solves only these)."""
        out: list[tuple[int, ...]] = [(self.start_state,)]
        for t in range(self.counts.size):
            now = np.array(out[-1])
            nxt = set(self.step(t, now, False)[0].tolist())
            if self.counts[t]:
                nxt |= set(self.step(t, now, True)[0].tolist())
            out.append(tuple(sorted(nxt)))
        return out

    def missed(self, reached: npt.ArrayLike) -> int:
        """Clean-outs missed along a trajectory: ``reached`` (N,) per step, its end-of-step level at
        the clean-out level."""
        r = np.asarray(reached, dtype=bool)
        state, total = self.start_state, 0
        for t in np.flatnonzero(self.counts | self.block_end):
            s, m = self.step(int(t), state, r[t])
            state, total = int(s), total + int(m)
        return total


class CleanoutClock:
    """The rules' clean-out schedule in a closed loop, from the levels and times observed.

    Due ``every_h − lead_h`` after the level last reached the clean-out level (the start counts:
    nothing before it is known), or, with a ``window_h``, inside the window (local time of
    ``obs.time_utc``, :func:`in_window`; ignored without a time) once ``every_h − 24 h + window
    length`` have passed; under way (``cleaning``) from then until the level reaches it
    (:func:`wetwell.alarm.cleaned`); ``done`` counts the clean-outs completed. One call of
    :meth:`update` per control step.
    """

    def __init__(self, station: Station) -> None:
        if station.cleanout is None:
            raise ValueError(
                f"station {station.name!r} has no cleanout: section; there is no clean-out to time"
            )
        self.station = station
        self.cleanout = station.cleanout
        self.since_s = 0.0  # [s] since the level last reached the clean-out level (or the start)
        self.cleaning = False
        self.done = 0

    def update(self, obs: Observation) -> bool:
        """Advance one control step with this step's observation; True while a clean-out is under way."""
        self.since_s += self.station.step_s
        if cleaned(obs.level_m, self.cleanout):
            if self.cleaning:
                self.done += 1
            self.cleaning = False
            self.since_s = 0.0
        elif not self.cleaning and self.due(obs):
            self.cleaning = True
        return self.cleaning

    def steps_left(self, obs: Observation) -> int | None:
        """How many steps after this one still end inside the clean-out window (``j`` ≥ 0: a level
        reached by the end of step ``obs.step + j`` counts; −1: this step's end lies outside it),
        read off the schedule's own window (:meth:`CleanoutSchedule.of`, its ``counts``); None
        without a ``window_h`` or without a time."""
        if self.cleanout.window_h is None or obs.time_utc is None:
            return None
        counts = CleanoutSchedule.of(self.station, window_steps(self.station) + 1, obs.time_utc).counts
        outside = np.flatnonzero(~counts)
        return int(outside[0] if outside.size else counts.size) - 1

    def due(self, obs: Observation) -> bool:
        """The schedule asks for a clean-out now (class docstring)."""
        c = self.cleanout
        elapsed_h = self.since_s / 3600.0
        if c.window_h is None or obs.time_utc is None:
            return elapsed_h >= c.every_h - c.lead_h
        a, b = c.window_h
        inside = in_window(c.window_h, pd.DatetimeIndex([obs.time_utc]), cleanout_timezone(self.station))[0]
        return bool(inside and elapsed_h >= c.every_h - 24.0 + (b - a) % 24.0)
