"""The supervisor's limits and its per-step shaping of power set-points, written once.

:class:`SafetyLimits` is the ``safety:`` block of a tag map: the level guards, the rate limit,
the policy's time budget, the recovery. What the supervisor does to a policy's power
set-points on a step — the rate limit (:func:`rate_limit_frac`), the fixed-speed snap and
offline pumps stopped (:func:`snap_frac`), the two level guards (:class:`LevelGuards`, the low
one's cap :func:`step_down_frac`), chained by :class:`SetpointShaper` — is vectorised over a
batch of slots: :class:`~wetwell.control.safety.SafetySupervisor` calls it with one slot, the
training environment (``wetwell.emulator.env``, ``EnvConfig.supervisor``) with many, so an
agent is trained under what it will run with. This module knows nothing of the fallback
controller, the motor limits or the service; :mod:`wetwell.control.safety` does.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from wetwell.config import Station
from wetwell.control.base import FloatArray
from wetwell.errors import ConfigError

__all__ = [
    "LevelGuards",
    "SafetyLimits",
    "SetpointShaper",
    "rate_limit_frac",
    "snap_frac",
    "step_down_frac",
]


class SafetyLimits(BaseModel):
    """Limits and fallback triggers of the supervisor (the ``safety:`` block of a tag map)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    guard_level_m: float | None = Field(
        default=None,
        gt=0,
        description="at or above this level [m] the fallback takes over; None: guard_below_alarm_m "
        "below the station's levels.alarm_m",
    )
    guard_below_alarm_m: float = Field(
        default=0.2,
        gt=0,
        description="the guard's distance below the alarm level when guard_level_m is not given [m]",
    )
    guard_release_m: float = Field(
        0.3, ge=0, description="the guard releases this far [m] below guard_level_m"
    )
    low_guard_above_band_m: float = Field(
        default=0.3,
        ge=0,
        description="at or below levels.band_low_m + this [m] the fallback takes over and the pumps step down",
    )
    guard_look_ahead: bool = Field(
        default=False,
        description="the high-level guard also acts when the level one step ahead at the last step's "
        "rise reaches guard_level_m (off: on the level alone); see docs/service.md for what it costs",
    )
    guard_action: Literal["all_on", "fallback"] = Field(
        default="all_on",
        description="what the high-level guard sends: every online pump at full speed (all_on) or "
        "the fallback controller's command (fallback)",
    )
    max_delta_frac: float = Field(
        default=0.5, gt=0, le=1, description="largest policy power change per step [-]"
    )
    max_delta_hz: float = Field(
        default=10.0, gt=0, description="largest policy frequency change per step [Hz]"
    )
    max_act_s: float = Field(default=1.0, gt=0, description="a policy slower than this [s] is overruled")
    recovery_steps: int = Field(
        default=2,
        ge=1,
        description="clean steps after a fault before the policy gets control back (the level guards hand back at once)",
    )

    def guard_m(self, station: Station) -> float:
        """The level [m] at or above which the high-level guard engages."""
        if self.guard_level_m is not None:
            return self.guard_level_m
        return station.levels.alarm_m - self.guard_below_alarm_m

    def check_against(self, station: Station) -> None:
        """The guard must lie below the station's alarm level (DIGEST §1: 7.2 m)."""
        guard_m = self.guard_m(station)
        if not guard_m < station.levels.alarm_m:
            raise ConfigError(
                f"safety.guard_level_m = {guard_m} m is not below the alarm level "
                f"levels.alarm_m = {station.levels.alarm_m} m of station {station.name!r}; "
                f"set it a few decimetres lower (e.g. {station.levels.alarm_m - 0.2:.1f})"
            )
        if not guard_m - self.guard_release_m > station.levels.bottom_m:
            raise ConfigError(
                f"safety.guard_release_m = {self.guard_release_m} m puts the release level below the "
                f"bottom level {station.levels.bottom_m} m; use a smaller release"
            )
        low_m = self.low_guard_m(station)
        if not low_m + self.guard_release_m < guard_m - self.guard_release_m:
            raise ConfigError(
                f"safety.low_guard_above_band_m = {self.low_guard_above_band_m} m puts the low-level guard "
                f"({low_m:.2f} m, released {self.guard_release_m} m higher) into the high-level guard's "
                f"range (released below {guard_m - self.guard_release_m:.2f} m); use a smaller value"
            )

    def low_guard_m(self, station: Station) -> float:
        """The level [m] at or below which the low-level guard engages."""
        return station.levels.band_low_m + self.low_guard_above_band_m


# ---------------------------------------------------------------- the shared shaping
# Vectorised over a batch: arrays (..., n_pumps) and per-slot levels (...,).


def rate_limit_frac(v: FloatArray, ref: FloatArray, max_delta_frac: float, stop_frac: float) -> FloatArray:
    """Power set-points ``v`` [-] (in [0, 1]) within ``max_delta_frac`` of the last ones ``ref`` [-].

    Stopping (a set-point at or below ``stop_frac``) is always allowed; a start from standstill
    (``ref`` at or below ``stop_frac``) reaches at most max(``max_delta_frac``, ``stop_frac``);
    otherwise the set-point stays within ±``max_delta_frac`` of ``ref``. Shapes broadcast.
    """
    ref = np.clip(ref, 0.0, 1.0)
    d = max_delta_frac
    lo = np.where(v <= stop_frac, 0.0, ref - d)
    hi = ref + np.where(ref <= stop_frac, max(d, stop_frac), d)
    stepped = np.where(v <= stop_frac, v, np.clip(v, lo, hi))
    return np.asarray(np.clip(stepped, 0.0, 1.0), dtype=float)


def snap_frac(v: FloatArray, online: np.ndarray, is_vfd: np.ndarray) -> FloatArray:
    """Fixed-speed pumps on (1.0) at a set-point ≥ 0.5, else stopped; pumps not online stopped."""
    v = np.where(~is_vfd, np.where(v >= 0.5, 1.0, 0.0), v)
    return np.asarray(np.where(online, v, 0.0), dtype=float)


def step_down_frac(
    v: FloatArray,
    level_m: FloatArray | float,
    low_on: np.ndarray | bool,
    is_vfd: np.ndarray,
    stop_frac: float,
    bottom_m: float,
) -> FloatArray:
    """The low-level guard's cap on power set-points ``v`` (..., n_pumps) [-].

    Where ``low_on`` (per slot) and the level [m] is finite: a running VFD (set-point above
    ``stop_frac``) at most at the stop threshold (which its drive realises at minimum speed,
    ``station/drives.py``), a fixed-speed pump stopped. At or below ``bottom_m`` every pump stops.
    A non-finite level leaves ``v`` as it is.
    """
    level = np.asarray(level_m, dtype=float)[..., None]
    low = np.asarray(low_on, dtype=bool)[..., None] & np.isfinite(level)
    floor = max(stop_frac, 1e-3)
    capped = np.where(is_vfd, np.where(v > stop_frac, np.minimum(v, floor), 0.0), 0.0)
    out = np.where(low, capped, v)
    return np.asarray(np.where(level <= bottom_m, 0.0, out), dtype=float)


class LevelGuards:
    """The supervisor's two level guards for ``n`` slots, with their hysteresis.

    High guard: on at or above ``limits.guard_m(station)`` — or, with ``guard_look_ahead``,
    when the level one step ahead at the last step's rate of rise is — off below it less
    ``guard_release_m``. Low guard: on when the level, or the level one step ahead at the last
    step's rate of fall, is at or below ``limits.low_guard_m(station)``; off above it plus
    ``guard_release_m``. A tank can move further in one step than any fixed margin: a storm's
    intake against a policy that pumps too little raised the default station's level 0.28 m
    in a 2-min step, past a guard 0.2 m below the alarm level that reads the level alone; the
    look-ahead on the rise stops that, but also takes over from a controller that fills fast
    and would stop in time (MPC, ``docs/service.md``), so it is opt-in. A non-finite level
    keeps a slot's guards (and its last level) as they were.
    """

    def __init__(self, station: Station, limits: SafetyLimits, n: int = 1) -> None:
        self.guard_m = limits.guard_m(station)
        self.low_m = limits.low_guard_m(station)
        self.release_m = limits.guard_release_m
        self.look_ahead = limits.guard_look_ahead
        self.high = np.zeros(n, dtype=bool)
        self.low = np.zeros(n, dtype=bool)
        self.prev_level_m = np.full(n, math.nan)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the guards and the last level of the slots in ``mask`` (default: all)."""
        m = np.ones(len(self.high), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.high[m], self.low[m], self.prev_level_m[m] = False, False, math.nan

    def update(self, level_m: FloatArray | float) -> None:
        """Step the guards on this step's level [m] (n,)."""
        lvl = np.broadcast_to(np.asarray(level_m, dtype=float), self.high.shape)
        fin = np.isfinite(lvl)
        change_m = lvl - self.prev_level_m
        known = np.isfinite(change_m)
        rise_ahead_m = np.where(known & self.look_ahead, lvl + np.maximum(change_m, 0.0), lvl)
        fall_ahead_m = np.where(known, lvl + np.minimum(change_m, 0.0), lvl)
        self.high = np.where(
            fin & (rise_ahead_m >= self.guard_m),
            True,
            np.where(fin & (lvl < self.guard_m - self.release_m), False, self.high),
        )
        self.low = np.where(
            fin & (fall_ahead_m <= self.low_m),
            True,
            np.where(fin & (fall_ahead_m > self.low_m + self.release_m), False, self.low),
        )
        self.prev_level_m = np.where(fin, lvl, self.prev_level_m)

    def state(self) -> dict[str, Any]:
        return {"high": self.high.copy(), "low": self.low.copy(), "prev_level_m": self.prev_level_m.copy()}

    def restore(self, state: dict[str, Any]) -> None:
        self.high = np.array(state["high"], dtype=bool)
        self.low = np.array(state["low"], dtype=bool)
        self.prev_level_m = np.array(state["prev_level_m"], dtype=float)


class SetpointShaper:
    """The supervisor's per-step shaping of power set-points for ``n`` slots (the training env's).

    :meth:`shape` does, per slot, what :class:`SafetySupervisor` sends for a policy's power
    command before the motor limits: the level guards stepped on the level; the command
    clipped to [0, 1], rate-limited against the last set-point (:func:`rate_limit_frac`),
    fixed-speed pumps snapped, offline pumps stopped (:func:`snap_frac`) and the low guard's
    cap (:func:`step_down_frac`). While a guard holds, the deployed supervisor sends its
    fallback's command without the rate limit; here the agent's command stands in for the
    fallback's (an environment has no rule control), shaped the same way, and with
    ``guard_action: all_on`` the high guard sends every online pump at 1.0.
    The motor limits follow (``control/limits.py``); the outflow limit is not applied here.
    """

    def __init__(self, station: Station, limits: SafetyLimits, n: int) -> None:
        limits.check_against(station)
        self.limits = limits
        self.guards = LevelGuards(station, limits, n)
        self.is_vfd = station.is_vfd
        self.stop_frac = float(station.control.power_stop_frac)
        self.bottom_m = station.levels.bottom_m

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.guards.reset(mask)

    @property
    def held(self) -> np.ndarray:
        """(n,) slots whose step was held by a level guard (the fallback's in deployment)."""
        return np.asarray(self.guards.high | self.guards.low)

    def shape(
        self, action: FloatArray, ref: FloatArray, online: np.ndarray, level_m: FloatArray
    ) -> FloatArray:
        """What the supervisor sends for ``action`` (n, n_pumps) [-] at ``level_m`` (n,) [m].

        ``ref`` (n, n_pumps) [-]: the last set-points sent (the measured power / rated where the
        last step was held by a guard, as the supervisor's reference falls back to the
        measurement); ``online`` (n, n_pumps). Steps the guards.
        """
        g = self.guards
        g.update(level_m)
        v = np.clip(np.asarray(action, dtype=float), 0.0, 1.0)
        own = rate_limit_frac(v, ref, self.limits.max_delta_frac, self.stop_frac)
        held = self.held[:, None]
        v = snap_frac(np.where(held, v, own), online, self.is_vfd)
        v = step_down_frac(v, level_m, g.low, self.is_vfd, self.stop_frac, self.bottom_m)
        if self.limits.guard_action == "all_on":
            v = np.where(g.high[:, None], np.where(online, 1.0, 0.0), v)
        return np.asarray(v, dtype=float)
