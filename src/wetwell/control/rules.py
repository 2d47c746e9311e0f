"""Today's rule control (DIGEST §2): hold the level at a fixed set-point.

A PI law turns the level error into the frequency of the modulating pumps; pumps are
staged in and out around it:

* level above set-point and the modulating pumps at maximum frequency for
  ``rules.start_delay_s`` → start one more pump; the pump stopped longest goes first;
* with one or two pumps running all modulate together; from three on, the two most
  recently started variable-speed pumps modulate and the others hold maximum frequency;
* the fixed-speed pump is a candidate only when three or more pumps are needed, and it is
  the first to stop when fewer are;
* level below set-point and the modulating pumps at minimum frequency for
  ``rules.stop_delay_s`` → stop the pump that has been running longest;
* high-level interlock (``rules.high_level_all_on_m``, optional): at or above it every
  online pump runs at maximum, as a high-level float switch does, until the level falls
  below ``rules.high_level_off_m``; it overrides the output only — the PI law and the
  staging run on underneath and take over where they stand when it releases.

Every number comes from the station file (levels, drive limits, tuning, control step).
"""

from __future__ import annotations

import numpy as np

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand

_EPS_HZ = 1e-6


class RuleController:
    """The baseline controller; sends frequency set-points [Hz]."""

    def __init__(self) -> None:
        self._station: Station | None = None
        self.running: list[int] = []  # pump indices, in the order they started
        self.interlock = False  # the high-level interlock is holding every pump at maximum
        self.starts = 0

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

    # ------------------------------------------------------------------ staging
    def _start_candidate(self, online: np.ndarray) -> int | None:
        needed = len(self.running) + 1
        cand = [
            i
            for i in range(len(online))
            if online[i] and i not in self.running and (self._is_vfd[i] or needed >= 3)
        ]
        if not cand:
            return None
        # Longest stopped first; ties by station order.
        return min(cand, key=lambda i: (self._stopped_at_s[i], i))

    def _stop_candidate(self) -> int:
        fixed = [i for i in self.running if not self._is_vfd[i]]
        if fixed and len(self.running) - 1 < 3:
            return fixed[0]
        return self.running[0]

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
        for i in [i for i in self.running if not online[i]]:
            self._stop(i)
        error_m = obs.level_m - st.levels.setpoint_m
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

        self._at_max_s = self._at_max_s + dt if (f_mod >= self._f_hi - _EPS_HZ and error_m > 0) else 0.0
        self._at_min_s = self._at_min_s + dt if (f_mod <= self._f_lo + _EPS_HZ and error_m < 0) else 0.0
        if self._at_max_s >= r.start_delay_s:
            nxt = self._start_candidate(online)
            if nxt is not None:
                self._start(nxt)
            self._at_max_s = 0.0
        elif self._at_min_s >= r.stop_delay_s:
            self._stop(self._stop_candidate())
            self._at_min_s = 0.0

        freq = self._frequencies(f_mod, st.n_pumps)
        if r.high_level_all_on_m is not None:
            off_m = r.high_level_off_m if r.high_level_off_m is not None else r.high_level_all_on_m
            if obs.level_m >= r.high_level_all_on_m:
                self.interlock = True
            elif obs.level_m < off_m:
                self.interlock = False
            if self.interlock:  # an override of the output only: the PI and the staging run on
                freq = np.where(online, self._full_hz, 0.0)
        return PumpCommand(freq_hz=freq)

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
