"""Today's rule control (DIGEST §2): hold the level at a fixed set-point.

A PI law turns the level error into the frequency of the modulating pumps; pumps are
staged in and out around it:

* level above set-point and the modulating pumps at maximum frequency for
  ``rules.start_delay_s`` → start one more pump: of the type of the pump stopped longest (or,
  with ``alternation.sizes: smallest_first``, of the smallest type; one type of VFD at the
  paper's station), within it the pump stopped longest — or, with ``alternation.by:
  run_hours``, the one with the fewest run hours;
* with one or two pumps running all modulate together; from three on, the two most
  recently started variable-speed pumps modulate and the others hold maximum frequency;
* the fixed-speed pump is a candidate only when three or more pumps are needed, and it is
  the first to stop when fewer are;
* level below set-point and the modulating pumps at minimum frequency for
  ``rules.stop_delay_s`` → stop a pump of the type of the pump running longest (``sizes:
  smallest_first``: the largest type running): the one running longest (``by: run_hours``: the
  one with the most run hours);
* motor limits (``pumps[].limits``): a pump whose start would break a limit is passed over
  for the next candidate (none: the start waits), a pump that has not run its minimum is not
  stopped (the stop waits) — the same :class:`~wetwell.control.limits.MotorLimiter` the
  supervisor enforces;
* clean-out (``cleanout:``): once due — ``every_h − lead_h`` after the last time the level
  reached the clean-out level, or, with a ``window_h``, inside the window once
  ``every_h − 24 h + window length`` have passed — the set-point becomes ``cleanout.level_m``
  until the level reaches it (:func:`wetwell.alarm.cleaned`; the reckoning is
  :class:`~wetwell.control.cleanout.CleanoutClock`); the window reads the local time
  of ``Observation.time_utc`` (the tariff's zone, else UTC) and is ignored without one;
* outflow limit (``outflow_max_m3h``, what the downstream plant accepts): below
  ``levels.alarm_m`` the output is cut to keep the outflow under it
  (:class:`~wetwell.control.outflow.OutflowCap`, the reckoning the supervisor uses: the
  modulating pumps slow down, and a pump stops only if all at their minimum are still above —
  the fixed-speed pump first, a pump its minimum run holds never); while the output is cut no
  further pump is staged in (it would only be slowed back). At or above the alarm level, and
  while the high-level interlock holds, the cap is lifted: overflow protection beats the
  plant's limit; and a motor's minimum run beats it too (the cut comes after the limits);
* high-level interlock (``rules.high_level_all_on_m``, optional): at or above it every
  online pump runs at maximum, as a high-level float switch does, until the level falls
  below ``rules.high_level_off_m``; it overrides the output only — the PI law and the
  staging run on underneath and take over where they stand when it releases. It starts only
  pumps whose motor limits allow a start.

Every number comes from the station file (levels, drive limits, tuning, control step).
"""

from __future__ import annotations

import numpy as np

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.cleanout import CleanoutClock
from wetwell.control.limits import MotorLimiter
from wetwell.control.outflow import OutflowCap

_EPS_HZ = 1e-6


class RuleController:
    """The baseline controller; sends frequency set-points [Hz].

    ``cleaning`` is True from the step a clean-out falls due until the level reaches it: the
    :class:`~wetwell.control.safety.SafetySupervisor` reads it from its fallback to run the
    clean-out for a controller that does not (``does_cleanout``).
    """

    #: It runs the station's clean-out itself: a supervisor leaves it be.
    does_cleanout = True

    def __init__(self) -> None:
        self._station: Station | None = None
        self.running: list[int] = []  # pump indices, in the order they started
        self.interlock = False  # the high-level interlock is holding every pump at maximum
        self._clock: CleanoutClock | None = None  # the clean-out's due and done, with a cleanout:
        self.starts = 0
        self.capped = False  # the last output was cut to the outflow limit

    def reset(self, station: Station) -> None:
        self._station = station
        n = station.n_pumps
        self._is_vfd = station.is_vfd
        self._min_hz = np.array([p.drive.min_freq_hz for p in station.pumps])
        self._max_hz = np.array([p.drive.max_freq_hz for p in station.pumps])
        self._rated_hz = np.array([p.drive.rated_freq_hz for p in station.pumps])
        self._full_hz = np.where(self._is_vfd, self._max_hz, self._rated_hz)  # full speed per pump
        vfd = self._is_vfd
        # The modulating frequency range: one that every VFD can follow.
        self._f_lo = float(self._min_hz[vfd].max()) if vfd.any() else 0.0
        self._f_hi = float(self._max_hz[vfd].min()) if vfd.any() else 0.0
        self.running = []
        self.starts = 0
        self._t_s = 0.0
        self._stopped_at_s = np.zeros(n)
        self._integral_hz = self._f_lo
        self._at_max_s = 0.0
        self._at_min_s = 0.0
        self.interlock = False
        self._rated_kw = np.array([p.rated_power_kw for p in station.pumps])
        self._by_hours = station.alternation.by == "run_hours"
        self._smallest_first = station.alternation.sizes == "smallest_first"
        self._types = station.pump_types
        self.run_hours = np.zeros(n)
        self._motors = MotorLimiter(station, 1) if station.has_motor_limits else None
        self._first = True
        self._clock = CleanoutClock(station) if station.cleanout is not None else None
        self._cap = OutflowCap.of(station)
        self.capped = False

    # ------------------------------------------------------------------ staging
    def _may(self) -> tuple[np.ndarray, np.ndarray]:
        """(may start, may stop) per pump under the motor limits (everything, without limits)."""
        if self._motors is None:
            n = len(self._is_vfd)
            return np.ones(n, dtype=bool), np.ones(n, dtype=bool)
        start, stop = self._motors.allowed()
        return start[0] | self._motors.running[0], stop[0] | ~self._motors.running[0]

    def _start_candidate(self, online: np.ndarray) -> int | None:
        needed = len(self.running) + 1
        may_start, _ = self._may()
        cand = [
            i
            for i in range(len(online))
            if online[i] and i not in self.running and (self._is_vfd[i] or needed >= 3) and may_start[i]
        ]
        if not cand:
            return None
        # The type: the smallest (sizes: smallest_first) or that of the pump stopped longest.
        if self._smallest_first:
            t = self._types[min(cand, key=lambda i: (self._rated_kw[i], self._stopped_at_s[i], i))]
        else:
            t = self._types[min(cand, key=lambda i: (self._stopped_at_s[i], i))]
        cand = [i for i in cand if self._types[i] == t]
        # Within it: the fewest run hours (alternation) or the longest stopped.
        key = self.run_hours if self._by_hours else self._stopped_at_s
        return min(cand, key=lambda i: (key[i], i))

    def _stop_candidate(self) -> int | None:
        _, may_stop = self._may()
        fixed = [i for i in self.running if not self._is_vfd[i] and may_stop[i]]
        if fixed and len(self.running) - 1 < 3:
            return fixed[0]
        cand = [i for i in self.running if may_stop[i]]  # in start order: running longest first
        if not cand:
            return None
        if self._smallest_first:  # the largest type running
            t = self._types[max(cand, key=lambda i: (self._rated_kw[i], -self.running.index(i)))]
        else:
            t = self._types[cand[0]]
        cand = [i for i in cand if self._types[i] == t]
        if self._by_hours:
            return max(cand, key=lambda i: (self.run_hours[i], -self.running.index(i)))
        return cand[0]

    def _start(self, i: int) -> None:
        self.running.append(i)
        self.starts += 1

    def _stop(self, i: int) -> None:
        self.running.remove(i)
        self._stopped_at_s[i] = self._t_s

    # ------------------------------------------------------------------ the law
    def act(self, obs: Observation) -> PumpCommand:
        st = self._station
        if st is None:
            raise RuntimeError("RuleController.reset(station) must be called before act()")
        dt = st.step_s
        self._t_s += dt
        online = np.asarray(obs.online, dtype=bool)
        ran = np.asarray(obs.power_kw, dtype=float) > 0  # what the last step did
        if self._motors is not None:
            if self._first:
                self._motors.reset(running=ran[None, :])
            else:
                self._motors.commit(ran[None, :])
        if not self._first:
            self.run_hours += ran * (dt / 3600.0)
        self._first = False
        for i in [i for i in self.running if not online[i]]:
            self._stop(i)
        error_m = obs.level_m - self._setpoint_m(obs, st)
        r = st.rules

        if not self.running:
            if error_m > 0:
                first = self._start_candidate(online)
                if first is not None:
                    self._start(first)
                    self._integral_hz = self._f_lo
                    self._at_max_s = self._at_min_s = 0.0
            if not self.running:
                return PumpCommand(freq_hz=np.zeros(st.n_pumps))

        raw = self._integral_hz + r.kp_hz_per_m * error_m
        f_mod = min(max(raw, self._f_lo), self._f_hi)
        # Anti-windup: integrate only while the output is not pushed further into a limit.
        if not ((raw >= self._f_hi and error_m > 0) or (raw <= self._f_lo and error_m < 0)):
            self._integral_hz += r.ki_hz_per_m_s * error_m * dt
        self._integral_hz = min(max(self._integral_hz, self._f_lo - 10.0), self._f_hi + 10.0)

        at_max = f_mod >= self._f_hi - _EPS_HZ and error_m > 0 and not self.capped
        self._at_max_s = self._at_max_s + dt if at_max else 0.0
        self._at_min_s = self._at_min_s + dt if (f_mod <= self._f_lo + _EPS_HZ and error_m < 0) else 0.0
        if self._at_max_s >= r.start_delay_s:
            nxt = self._start_candidate(online)
            if nxt is not None:
                self._start(nxt)
            self._at_max_s = 0.0
        elif self._at_min_s >= r.stop_delay_s:
            out = self._stop_candidate()
            if out is not None:  # else a motor's minimum run holds the stop: try again next step
                self._stop(out)
                self._at_min_s = 0.0

        freq = self._frequencies(f_mod, st.n_pumps)
        if r.high_level_all_on_m is not None:
            off_m = r.high_level_off_m if r.high_level_off_m is not None else r.high_level_all_on_m
            if obs.level_m >= r.high_level_all_on_m:
                self.interlock = True
            elif obs.level_m < off_m:
                self.interlock = False
            if self.interlock:  # an override of the output only: the PI and the staging run on
                may_start, _ = self._may()
                freq = np.where(online & ((freq > 0) | may_start), self._full_hz, 0.0)
        freq = self._within_motor_limits(freq, online)
        if self._cap is not None:  # last: it sees every pump the limits hold on
            freq = self._within_outflow_cap(freq, obs, online)
        return PumpCommand(freq_hz=freq)

    def _within_motor_limits(self, freq: np.ndarray, online: np.ndarray) -> np.ndarray:
        """The output with what the limiter forbids undone: a pump the interlock's release (or
        anything else) would stop before its minimum run runs on at its minimum frequency."""
        if self._motors is None:
            return freq
        run, changes = self._motors.enforce((freq > 0)[None, :], online[None, :])
        out = freq.copy()
        for _, i, why in changes:
            out[i] = (
                0.0
                if why.startswith("start_refused")
                else (self._min_hz[i] if self._is_vfd[i] else self._rated_hz[i])
            )
        return out

    def _within_outflow_cap(self, freq: np.ndarray, obs: Observation, online: np.ndarray) -> np.ndarray:
        """The output cut to the outflow limit (module docstring); a pump the cut stops leaves the staging."""
        cap = self._cap
        assert cap is not None
        self.capped = False
        if self.interlock or not cap.applies(obs.level_m) or not np.isfinite(obs.inflow_m3h):
            return freq
        speed = cap.speeds(freq, False, online, obs.level_m)
        _, may_stop = self._may()
        # fixed-speed first, then in start order (running longest first), then what the limits hold on
        fixed = [i for i in self.running if not self._is_vfd[i]]
        order = fixed + [i for i in self.running if self._is_vfd[i]]
        order += [i for i in range(len(freq)) if freq[i] > 0 and i not in order]
        new, stopped, cut = cap.cut(speed, obs.level_m, obs.inflow_m3h, may_stop, order)
        if not cut:
            return freq
        self.capped = True
        for i in np.flatnonzero(stopped):
            if int(i) in self.running:
                self._stop(int(i))
        return np.where(new > 0, np.where(self._is_vfd, new * self._rated_hz, self._rated_hz), 0.0)

    # ------------------------------------------------------------------ clean-out
    @property
    def cleaning(self) -> bool:
        """A clean-out (pump-down) is under way: due by the schedule, the level not yet at it."""
        return self._clock is not None and self._clock.cleaning

    @property
    def cleanouts(self) -> int:
        """Clean-outs completed since :meth:`reset`."""
        return self._clock.done if self._clock is not None else 0

    def _setpoint_m(self, obs: Observation, st: Station) -> float:
        """The level the PI holds: the set-point, or the clean-out level while a pump-down is due
        (:class:`~wetwell.control.cleanout.CleanoutClock`, the one reckoning of due and done)."""
        if self._clock is None or st.cleanout is None:
            return st.levels.setpoint_m
        return st.cleanout.level_m if self._clock.update(obs) else st.levels.setpoint_m

    def _frequencies(self, f_mod: float, n_pumps: int) -> np.ndarray:
        freq = np.zeros(n_pumps)
        vfd_running = [i for i in self.running if self._is_vfd[i]]
        modulating = set(vfd_running[-2:])
        for i in self.running:
            if not self._is_vfd[i]:
                freq[i] = self._rated_hz[i]
            elif i in modulating:
                freq[i] = f_mod
            else:
                freq[i] = self._max_hz[i]
        return freq
