"""The downstream plant's limit, defined once: what the station may send it (``outflow_max_m3h``).

:class:`OutflowCap` serves the two controllers that must keep the limit on whatever they send
— today's rules (``control/rules.py``) and the :class:`~wetwell.control.safety.SafetySupervisor`
— the same way (the optimum prices a step above it as an alarm record, ``control/optimum.py``;
the KPIs count such steps, ``evaluate/kpis.py``).

The reckoning: a command's outflow is the operating point of the pump curves on the rising
main (:func:`wetwell.station.hydraulics.operating_point`, the same physics as the virtual
station) at the *highest level the step can reach*. At fixed speeds, and at fixed power
set-points, the outflow grows with the level (less static lift), and over one step of length
``Δt`` the level can rise by at most ``(intake − outflow) · Δt / area``; with the outflow at
the cap that is :meth:`OutflowCap.reckon_level_m`. A command above the cap there is cut:

1. the running variable-speed pumps slow down together (each from its speed towards its
   minimum, by one common share found by bisection) until the outflow is ``margin`` below the
   cap (0.5 %: what the substeps of the physics may add to the reckoning — a power set-point
   is met at the head of the previous substep, so the step after a flat-out step, at a much
   higher friction head, overshoots by up to 0.2 % on the default station);
2. if every one at its minimum is still above, pumps stop one at a time, in the caller's order
   (the fixed-speed pump first by default), and only those the caller allows to stop (the
   motor limits' minimum run); then step 1 again from full speed, so the cut stays as close
   under the cap as the pumps allow.

**Overflow protection beats the plant's limit**: at or above ``levels.alarm_m`` nothing is
cut (:meth:`OutflowCap.applies`), so the rules' high-level interlock and the supervisor's guard
keep every pump they need. Without ``outflow_max_m3h`` there is nothing to keep.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.station.drives import DriveSet, speed_from_frequency, speed_from_power
from wetwell.station.hydraulics import PumpSet, electrical_power_kw, operating_point
from wetwell.station.tank import TankGeometry

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: The name of the limit in :attr:`~wetwell.control.safety.Decision.limited` (the service logs
#: it as ``limit:outflow_max:…``).
LIMIT_NAME = "outflow_max"
#: The cut aims this share below the cap [-].
MARGIN = 5e-3
_BISECTIONS = 30


class CommandFlow:
    """What a command makes the pumps deliver, from the station file's pumps, drives and tank.

    The one reckoning of "this command at this level gives this outflow" below the physics
    itself (:mod:`wetwell.station.hydraulics`, :mod:`wetwell.station.drives`): for the outflow
    limit (:class:`OutflowCap`) and the supervisor's look-ahead on the command it is about to
    send (``safety.guard_look_ahead: command``, :class:`~wetwell.control.shaping.LevelGuards`).
    """

    def __init__(self, station: Station) -> None:
        self.pumps = PumpSet.from_station(station)
        self.drives = DriveSet.from_station(station)
        self.tank = TankGeometry.from_station(station)
        self.alarm_m = float(station.levels.alarm_m)
        self.bottom_m = float(station.levels.bottom_m)
        self.step_s = float(station.step_s)
        self.rated_kw = np.array([p.rated_power_kw for p in station.pumps], dtype=float)

    def outflow_m3h(self, speed: npt.ArrayLike, level_m: float) -> float:
        """Outflow [m³/h] of the pumps at ``speed`` (ratios, 0 stopped) from a tank at ``level_m``."""
        s = np.asarray(speed, dtype=float)
        if level_m <= self.bottom_m or not (s > 0).any():
            return 0.0
        _, flows = operating_point(s, float(level_m), self.pumps)
        return float(np.sum(flows)) * 3600.0

    def speeds(
        self, values: npt.ArrayLike, is_power: bool, online: npt.ArrayLike, level_m: float
    ) -> FloatArray:
        """The speeds a command's set-points give at ``level_m``: frequencies directly, power
        set-points by the drive's power loop at the operating head (two rounds, as the planners')."""
        on = np.asarray(online, dtype=bool)
        if not is_power:
            return speed_from_frequency(values, on, self.drives)
        head = self.pumps.discharge_elevation_m - float(level_m)
        speed = np.zeros(self.rated_kw.size)
        for _ in range(2):
            speed = speed_from_power(values, on, head, self.drives, self.pumps)
            head = float(operating_point(speed, float(level_m), self.pumps)[0])
        return speed

    def power_frac(self, speed: npt.ArrayLike, level_m: float) -> FloatArray:
        """The power set-points [-] that run ``speed`` at ``level_m`` (the inverse of :meth:`speeds`)."""
        s = np.asarray(speed, dtype=float)
        head, flows = operating_point(s, float(level_m), self.pumps)
        frac = electrical_power_kw(flows, head, s, self.pumps) / self.rated_kw
        # a running pump keeps at least the stop threshold (a VFD at it runs at its minimum speed)
        floor = np.where(self.drives.is_vfd, max(self.drives.power_stop_frac, 1e-3), 1.0)
        return np.where(s > 0, np.clip(np.maximum(frac, floor), 0.0, 1.0), 0.0)

    def level_after_m(self, level_m: float, inflow_m3h: float, outflow_m3h: float) -> float:
        """The level [m] one step of ``inflow_m3h`` in and ``outflow_m3h`` out leaves from ``level_m``
        (the tank's geometry; no bypass, so above the alarm level an upper bound)."""
        change_m3 = (float(inflow_m3h) - float(outflow_m3h)) * self.step_s / 3600.0
        volume_m3 = float(self.tank.volume(level_m)) + change_m3
        return float(self.tank.level(volume_m3 if volume_m3 > 0.0 else 0.0))

    def command_level_m(
        self, values: npt.ArrayLike, is_power: bool, online: npt.ArrayLike, level_m: float, inflow_m3h: float
    ) -> float:
        """The level [m] a step of the command ``values`` leaves with ``inflow_m3h`` coming in: its
        outflow reckoned at the level it starts from (less static lift as the level rises only adds
        outflow, so the reckoning errs high)."""
        speed = self.speeds(values, is_power, online, level_m)
        return self.level_after_m(level_m, inflow_m3h, self.outflow_m3h(speed, level_m))


class OutflowCap(CommandFlow):
    """``station.outflow_max_m3h`` kept on pump speeds (see the module docstring)."""

    def __init__(self, station: Station, margin: float = MARGIN) -> None:
        if station.outflow_max_m3h is None:
            raise ValueError(f"station {station.name!r} has no outflow_max_m3h")
        super().__init__(station)
        self.cap_m3h = float(station.outflow_max_m3h)
        self.target_m3h = self.cap_m3h * (1.0 - margin)

    @classmethod
    def of(cls, station: Station) -> OutflowCap | None:
        """The station's cap, or None without ``outflow_max_m3h``."""
        return cls(station) if station.outflow_max_m3h is not None else None

    # ------------------------------------------------------------------ reckoning
    def applies(self, level_m: float) -> bool:
        """The cap holds below the alarm level (overflow protection beats the plant's limit)."""
        return bool(np.isfinite(level_m) and level_m < self.alarm_m)

    def reckon_level_m(self, level_m: float, inflow_m3h: float) -> float:
        """The highest level [m] one step at the cap can reach from ``level_m`` with ``inflow_m3h``."""
        rise_m3 = max(float(inflow_m3h) - self.cap_m3h, 0.0) * self.step_s / 3600.0
        if not np.isfinite(rise_m3):
            return float(level_m)
        return float(self.tank.level(self.tank.volume(level_m) + rise_m3))

    # ------------------------------------------------------------------ the cut
    def cut(
        self,
        speed: npt.ArrayLike,
        level_m: float,
        inflow_m3h: float,
        may_stop: npt.ArrayLike | None = None,
        stop_order: Sequence[int] | None = None,
    ) -> tuple[FloatArray, BoolArray, bool]:
        """``speed`` within the cap: ``(speeds, stopped (n,), cut?)``; unchanged where it holds.

        ``may_stop`` (n,): pumps the cut may stop (default all); ``stop_order``: the order it
        stops them in (default: fixed-speed pumps first, then the largest flow first).
        """
        s = np.asarray(speed, dtype=float).copy()
        n = s.size
        stopped = np.zeros(n, dtype=bool)
        if not self.applies(level_m):
            return s, stopped, False
        lv = self.reckon_level_m(level_m, inflow_m3h)
        if self.outflow_m3h(s, lv) <= self.target_m3h:
            return s, stopped, False
        allow = np.ones(n, dtype=bool) if may_stop is None else np.asarray(may_stop, dtype=bool)
        order = list(stop_order) if stop_order is not None else self._default_order(s, lv)
        top = s.copy()
        while True:
            slowed = self._slow_down(top, lv)
            if self.outflow_m3h(slowed, lv) <= self.target_m3h:
                return slowed, stopped, True
            nxt = next((i for i in order if top[i] > 0 and allow[i] and not stopped[i]), None)
            if nxt is None:  # nothing more may stop: the least the pumps allowed
                return slowed, stopped, True
            top[nxt] = 0.0
            stopped[nxt] = True

    def _default_order(self, s: FloatArray, level_m: float) -> list[int]:
        _, flows = operating_point(s, float(level_m), self.pumps)
        return sorted(
            (i for i in range(s.size) if s[i] > 0),
            key=lambda i: (bool(self.drives.is_vfd[i]), -float(flows[i])),
        )

    def _slow_down(self, s: FloatArray, level_m: float) -> FloatArray:
        """The running VFDs moved by one common share x ∈ [0, 1] from their minimum (0) to ``s`` (1):
        the largest x whose outflow is at or below the target (x = 0 if none)."""
        vfd = self.drives.is_vfd & (s > 0)
        low = np.where(vfd, np.minimum(self.drives.min_speed_ratio, s), s)

        def at(x: float) -> FloatArray:
            return np.where(vfd, low + x * (s - low), s)

        if not vfd.any() or self.outflow_m3h(at(0.0), level_m) > self.target_m3h:
            return at(0.0)
        lo, hi = 0.0, 1.0
        for _ in range(_BISECTIONS):
            mid = 0.5 * (lo + hi)
            if self.outflow_m3h(at(mid), level_m) <= self.target_m3h:
                lo = mid
            else:
                hi = mid
        return at(lo)
