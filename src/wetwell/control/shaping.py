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
from pydantic import BaseModel, ConfigDict, Field, field_validator

from wetwell.config import Station
from wetwell.control.base import FloatArray
from wetwell.control.outflow import CommandFlow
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
    guard_look_ahead: Literal["off", "rise", "command"] = Field(
        default="off",
        description="what else engages the high-level guard than the level at guard_level_m: "
        "off (nothing), rise (the level one step ahead at the last step's rise) or command (the level "
        "the command about to be sent would leave after one step, from the station file's pumps and "
        "the measured intake); see docs/service.md for what each costs",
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

    @field_validator("guard_look_ahead", mode="before")
    @classmethod
    def _look_ahead_words(cls, v: object) -> object:
        # YAML 1.1 (PyYAML) reads an unquoted off / no / false as False: that is "off"
        if v is False:
            return "off"
        if v is True:
            raise ValueError("true names no look-ahead; write rise or command (or off)")
        return v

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

    High guard: on at or above ``limits.guard_m(station)``, off below it less
    ``guard_release_m``. A tank can move further in one step than any fixed margin: a storm's
    intake against a policy that pumps too little raised the default station's level 0.28 m
    in a 2-min step, past a guard 0.2 m below the alarm level that reads the level alone
    (``docs/service.md``). ``guard_look_ahead`` engages it earlier:

    - ``rise``: when the level one step ahead at the last step's rise reaches the guard. It
      also takes over from a controller that fills fast and would stop in time (MPC);
    - ``command``: when the level the command about to be sent would leave after one step
      reaches it (:meth:`command_ahead`: the station file's pumps at that command, the measured
      intake plus its last rise). It acts on what the controller does about the rise, so a
      controller that answers it is left in charge.

    Low guard: on when the level, or the level one step ahead at the last step's rate of fall,
    is at or below ``limits.low_guard_m(station)``; off above it plus ``guard_release_m``. A
    non-finite level keeps a slot's guards (and its last level) as they were.
    """

    def __init__(self, station: Station, limits: SafetyLimits, n: int = 1) -> None:
        self.guard_m = limits.guard_m(station)
        self.low_m = limits.low_guard_m(station)
        self.release_m = limits.guard_release_m
        self.mode = limits.guard_look_ahead
        self.flow = CommandFlow(station) if self.mode == "command" else None
        self.high = np.zeros(n, dtype=bool)
        self.low = np.zeros(n, dtype=bool)
        self.prev_level_m = np.full(n, math.nan)
        self.prev_inflow_m3h = np.full(n, math.nan)

    def reset(self, mask: np.ndarray | None = None) -> None:
        """Forget the guards and the last level of the slots in ``mask`` (default: all)."""
        m = np.ones(len(self.high), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        self.high[m], self.low[m], self.prev_level_m[m] = False, False, math.nan
        self.prev_inflow_m3h[m] = math.nan

    def update(self, level_m: FloatArray | float) -> None:
        """Step the guards on this step's level [m] (n,)."""
        lvl = np.broadcast_to(np.asarray(level_m, dtype=float), self.high.shape)
        fin = np.isfinite(lvl)
        change_m = lvl - self.prev_level_m
        known = np.isfinite(change_m)
        rise_ahead_m = np.where(known & (self.mode == "rise"), lvl + np.maximum(change_m, 0.0), lvl)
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

    def intake_ahead_m3h(self, inflow_m3h: FloatArray | float) -> FloatArray:
        """The intake [m³/h] (n,) each slot reckons with over the next step: the measured one plus
        its last rise (a storm's rising limb goes on rising); remembers the measurements. Call it
        once a step; a non-finite measurement gives NaN (no look-ahead on the command)."""
        q = np.broadcast_to(np.asarray(inflow_m3h, dtype=float), self.high.shape)
        rise = np.where(np.isfinite(self.prev_inflow_m3h), q - self.prev_inflow_m3h, 0.0)
        self.prev_inflow_m3h = np.where(np.isfinite(q), q, self.prev_inflow_m3h)
        return np.asarray(q + np.maximum(np.where(np.isfinite(rise), rise, 0.0), 0.0), dtype=float)

    def command_ahead(
        self,
        i: int,
        values: FloatArray,
        is_power: bool,
        online: np.ndarray,
        level_m: float,
        intake_m3h: float,
    ) -> float | None:
        """With ``guard_look_ahead: command``, engage slot ``i``'s high guard if the command
        ``values`` [-] or [Hz] would leave the level at or above the guard after one step of
        ``intake_m3h`` (from :meth:`intake_ahead_m3h`); returns that level [m] when it engages, else None. A guard
        already on, a non-finite level or intake, or another mode: None."""
        flow = self.flow
        if flow is None or self.high[i] or not (math.isfinite(level_m) and math.isfinite(intake_m3h)):
            return None
        if flow.level_after_m(level_m, intake_m3h, 0.0) < self.guard_m:
            return None  # not even with every pump stopped
        ahead_m = flow.command_level_m(values, is_power, online, level_m, intake_m3h)
        if ahead_m < self.guard_m:
            return None
        self.high[i] = True
        return ahead_m

    def state(self) -> dict[str, Any]:
        return {
            "high": self.high.copy(),
            "low": self.low.copy(),
            "prev_level_m": self.prev_level_m.copy(),
            "prev_inflow_m3h": self.prev_inflow_m3h.copy(),
        }

    def restore(self, state: dict[str, Any]) -> None:
        self.high = np.array(state["high"], dtype=bool)
        self.low = np.array(state["low"], dtype=bool)
        self.prev_level_m = np.array(state["prev_level_m"], dtype=float)
        prev_in = state.get("prev_inflow_m3h")
        self.prev_inflow_m3h = (
            np.full(len(self.high), math.nan) if prev_in is None else np.array(prev_in, dtype=float)
        )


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
        self,
        action: FloatArray,
        ref: FloatArray,
        online: np.ndarray,
        level_m: FloatArray,
        inflow_m3h: FloatArray | None = None,
    ) -> FloatArray:
        """What the supervisor sends for ``action`` (n, n_pumps) [-] at ``level_m`` (n,) [m].

        ``ref`` (n, n_pumps) [-]: the last set-points sent (the measured power / rated where the
        last step was held by a guard, as the supervisor's reference falls back to the
        measurement); ``online`` (n, n_pumps); ``inflow_m3h`` (n,): the measured intake, which
        ``guard_look_ahead: command`` needs. Steps the guards.
        """
        g = self.guards
        g.update(level_m)
        v = np.clip(np.asarray(action, dtype=float), 0.0, 1.0)
        own = rate_limit_frac(v, ref, self.limits.max_delta_frac, self.stop_frac)
        held = self.held[:, None]
        v = snap_frac(np.where(held, v, own), online, self.is_vfd)
        v = step_down_frac(v, level_m, g.low, self.is_vfd, self.stop_frac, self.bottom_m)
        if g.mode == "command":
            if inflow_m3h is None:
                raise ValueError("guard_look_ahead: command needs the intake (inflow_m3h) of every slot")
            intake = g.intake_ahead_m3h(inflow_m3h)
            lvl = np.broadcast_to(np.asarray(level_m, dtype=float), g.high.shape)
            flow = g.flow
            assert flow is not None
            # only slots that could reach the guard with every pump stopped need the pump curves
            dry_m = flow.tank.level(flow.tank.volume(lvl) + np.maximum(intake, 0.0) * flow.step_s / 3600.0)
            for i in np.flatnonzero(~g.high & np.isfinite(lvl) & np.isfinite(intake) & (dry_m >= g.guard_m)):
                g.command_ahead(int(i), v[i], True, online[i], float(lvl[i]), float(intake[i]))
        if self.limits.guard_action == "all_on":
            v = np.where(g.high[:, None], np.where(online, 1.0, 0.0), v)
        return np.asarray(v, dtype=float)
