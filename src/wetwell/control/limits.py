"""Motor limits, defined once: what a start or a stop may do, for any number of slots at once.

A pump's ``limits:`` (:class:`wetwell.config.MotorLimits`) cap its starts in any 60 min and
any 24 h and set a minimum run and a minimum rest. :class:`MotorLimiter` keeps, per slot and
per pump, whether it runs, how long it has run or rested and its most recent start times, on a
clock of whole control steps. It serves everyone who must honour the limits the same way:

* the :class:`~wetwell.control.safety.SafetySupervisor` refuses a start and holds a stop
  (:meth:`MotorLimiter.enforce`, with a named reason per change);
* today's rules ask before staging a pump (:meth:`MotorLimiter.allowed`);
* the training and evaluation environments mask the agent's actions (:meth:`enforce` on
  ``n`` slots);
* the KPIs replay a run's command log and count every broken limit (:func:`violations`).

Conventions: a pump starts at the start of the step at which it first runs. Its run lasts
``(steps it ran) × step_s``; a stop is allowed once the run has lasted ``min_run_s``, a start
once the rest has lasted ``min_rest_s``. A start is allowed when fewer than
``max_starts_per_hour`` starts (and fewer than ``max_starts_per_day``) happened in the
60 min (24 h) before it. A limiter knows nothing before its reset: pumps may stop or start
at once and no earlier starts count. A pump that goes offline stops whatever its timers say
(that is no violation), and its rest begins.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Names of the limits, as they appear in reasons and in the KPIs.
LIMITS = ("max_starts_per_hour", "max_starts_per_day", "min_run_s", "min_rest_s")
HOUR_S, DAY_S = 3600.0, 86400.0
_EPS_S = 1e-6


@dataclass(frozen=True)
class LimitTable:
    """The station's limits as arrays (n_pumps,); a missing count is a very large one, a missing time 0."""

    max_per_hour: npt.NDArray[np.int64]
    max_per_day: npt.NDArray[np.int64]
    min_run_s: FloatArray
    min_rest_s: FloatArray
    step_s: float
    names: tuple[str, ...]

    @classmethod
    def of(cls, station: Station) -> LimitTable:
        big = np.iinfo(np.int32).max
        lim = [p.limits for p in station.pumps]
        return cls(
            max_per_hour=np.array([x.max_starts_per_hour or big for x in lim], dtype=np.int64),
            max_per_day=np.array([x.max_starts_per_day or big for x in lim], dtype=np.int64),
            min_run_s=np.array([x.min_run_s for x in lim], dtype=float),
            min_rest_s=np.array([x.min_rest_s for x in lim], dtype=float),
            step_s=float(station.step_s),
            names=tuple(p.name for p in station.pumps),
        )

    @property
    def memory(self) -> int:
        """Start times kept per pump: enough to judge the tighter window of every pump."""
        big = np.iinfo(np.int32).max
        counts = [int(c) for c in (*self.max_per_hour, *self.max_per_day) if c < big]
        return max(counts, default=0) + 1


class MotorLimiter:
    """Run/rest timers and start history of ``n`` slots × n_pumps (see the module docstring)."""

    def __init__(self, station: Station, n: int = 1) -> None:
        self.table = LimitTable.of(station)
        self.n = n
        p = station.n_pumps
        self.running = np.zeros((n, p), dtype=bool)
        self.since_s = np.full((n, p), np.inf)  # time since the last start or stop [s]
        self.starts_s = np.full((n, p, self.table.memory), -np.inf)  # most recent first
        self.t_s = np.zeros(n)  # clock: the start of the coming step [s]

    def reset(self, mask: BoolArray | None = None, running: npt.ArrayLike | None = None) -> None:
        """Forget the history of the slots in ``mask`` (all: None); ``running`` (n, P) their pumps' state."""
        m = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if running is None:
            self.running[m] = False
        else:
            self.running[m] = np.broadcast_to(np.asarray(running, dtype=bool), self.running.shape)[m]
        self.since_s[m] = np.inf
        self.starts_s[m] = -np.inf
        self.t_s[m] = 0.0

    def _window_ok(self, max_count: npt.NDArray[np.int64], window_s: float) -> BoolArray:
        # the max_count-th most recent start lies outside the window (or there is none)
        k = np.minimum(max_count - 1, self.table.memory - 1)
        kth = np.take_along_axis(
            self.starts_s, np.broadcast_to(k[None, :, None], (self.n, k.size, 1)), axis=2
        )[..., 0]
        return np.asarray((kth <= self.t_s[:, None] - window_s + _EPS_S) | (max_count >= self.table.memory))

    def start_refusal(self) -> list[tuple[str, BoolArray]]:
        """Per limit, where a start at the coming step would break it, (n, P) each."""
        t = self.table
        resting = ~self.running
        return [
            ("max_starts_per_hour", resting & ~self._window_ok(t.max_per_hour, HOUR_S)),
            ("max_starts_per_day", resting & ~self._window_ok(t.max_per_day, DAY_S)),
            ("min_rest_s", resting & (self.since_s + _EPS_S < t.min_rest_s[None, :])),
        ]

    def stop_refusal(self) -> BoolArray:
        """Where a stop at the coming step would cut a run short of ``min_run_s``, (n, P)."""
        return self.running & (self.since_s + _EPS_S < self.table.min_run_s[None, :])

    def allowed(self) -> tuple[BoolArray, BoolArray]:
        """(may start, may stop), (n, P) each, for the coming step."""
        no_start = np.zeros_like(self.running)
        for _, m in self.start_refusal():
            no_start |= m
        return ~self.running & ~no_start, self.running & ~self.stop_refusal()

    def enforce(
        self, want: npt.ArrayLike, online: npt.ArrayLike
    ) -> tuple[BoolArray, list[tuple[int, int, str]]]:
        """The running state (n, P) closest to ``want`` that breaks no limit, and each change made.

        Offline pumps stop regardless. Returns ``(running, changes)`` with ``changes`` a list of
        ``(slot, pump, reason)``, reason ``start_refused:<limit>`` or ``stop_held:min_run_s``.
        """
        want = np.broadcast_to(np.asarray(want, dtype=bool), self.running.shape).copy()
        on = np.broadcast_to(np.asarray(online, dtype=bool), self.running.shape)
        changes: list[tuple[int, int, str]] = []
        starting = want & ~self.running & on
        for name, refused in self.start_refusal():
            hit = starting & refused
            for s, p in zip(*np.nonzero(hit), strict=True):
                changes.append((int(s), int(p), f"start_refused:{name}"))
            want &= ~hit
            starting &= ~hit
        held = self.running & ~want & on & self.stop_refusal()
        for s, p in zip(*np.nonzero(held), strict=True):
            changes.append((int(s), int(p), "stop_held:min_run_s"))
        want |= held
        return want & on, changes

    def commit(self, running: npt.ArrayLike, mask: BoolArray | None = None) -> BoolArray:
        """Record the running state of the step just taken (n, P) and advance the clock; returns starts."""
        now = np.asarray(running, dtype=bool)
        m = np.ones(self.n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        now = np.where(m[:, None], now, self.running)
        started = now & ~self.running
        changed = now != self.running
        if started.any():
            s, p = np.nonzero(started)
            self.starts_s[s, p, 1:] = self.starts_s[s, p, :-1]
            self.starts_s[s, p, 0] = self.t_s[s]
        dt = self.table.step_s
        self.since_s = np.where(changed, dt, np.where(m[:, None], self.since_s + dt, self.since_s))
        self.running = now
        self.t_s = np.where(m, self.t_s + dt, self.t_s)
        return np.asarray(started)

    def state(self) -> dict[str, FloatArray]:
        return {k: np.array(getattr(self, k), copy=True) for k in ("running", "since_s", "starts_s", "t_s")}

    def restore(self, state: dict[str, FloatArray]) -> None:
        for k in ("running", "since_s", "starts_s", "t_s"):
            setattr(self, k, np.array(state[k], copy=True))


def running_of(values: npt.ArrayLike, is_power: bool, is_vfd: BoolArray, power_stop_frac: float) -> BoolArray:
    """Which pumps a command runs, as the drives realise it (``station/drives.py``).

    Frequencies: any value above 0. Power set-points: a VFD at or above ``power_stop_frac``
    (and above 0), a fixed-speed pump at or above 0.5.
    """
    v = np.asarray(values, dtype=float)
    if not is_power:
        return np.asarray(v > 0.0)
    return np.asarray(np.where(is_vfd, (v >= power_stop_frac) & (v > 0.0), v >= 0.5))


def violations(
    station: Station, running: npt.ArrayLike, online: npt.ArrayLike | None = None
) -> dict[str, int]:
    """Broken limits in a run's log: ``running`` (N, P) per step (a pump drew power), ``online`` (N, P).

    Each step's transitions are judged by the same :class:`MotorLimiter` that enforces them;
    the first row is the state the log starts in (nothing before it is known), and a stop
    forced by a pump going offline is no violation. Returns a count per limit.
    """
    r = np.asarray(running, dtype=bool)
    on = np.ones_like(r) if online is None else np.asarray(online, dtype=bool)
    lim = MotorLimiter(station, 1)
    out = dict.fromkeys(LIMITS, 0)
    if r.shape[0] == 0:
        return out
    # The first row is the state the log starts in: its history (and so its starts) is unknown.
    lim.reset(running=r[:1])
    lim.commit(r[:1])
    for k in range(1, r.shape[0]):
        starting = r[k] & ~lim.running[0]
        for name, refused in lim.start_refusal():
            out[name] += int(np.count_nonzero(starting & refused[0]))
        stopping = ~r[k] & lim.running[0] & on[k]
        out["min_run_s"] += int(np.count_nonzero(stopping & lim.stop_refusal()[0]))
        lim.commit(r[k][None, :])
    return out


def runs_and_rests(running: npt.ArrayLike, step_s: float) -> tuple[list[float], list[float]]:
    """Complete runs and rests [s] of every pump in a log (N, P); spells cut by the log's ends are left out."""
    r = np.asarray(running, dtype=bool)
    runs: list[float] = []
    rests: list[float] = []
    for p in range(r.shape[1]):
        x = r[:, p].astype(np.int8)
        edges = np.flatnonzero(np.diff(x)) + 1  # index where a spell starts
        bounds = np.concatenate([[0], edges, [x.size]])
        for a, b in zip(bounds[1:-2], bounds[2:-1], strict=True):  # spells with an edge at both ends
            (runs if x[a] else rests).append(float(b - a) * step_s)
    return runs, rests


def starts_log(running: npt.ArrayLike) -> npt.NDArray[np.int64]:
    """Starts per step and pump (N, P): running now, not the step before (the first row counts none)."""
    r = np.asarray(running, dtype=bool)
    out = np.zeros(r.shape, dtype=np.int64)
    out[1:] = r[1:] & ~r[:-1]
    return out


def worst_window_starts(running: npt.ArrayLike, step_s: float, window_s: float = HOUR_S) -> int:
    """The most starts of one pump within any ``window_s`` of the log (sliding over steps)."""
    s = starts_log(running)
    w = max(1, int(np.ceil(window_s / step_s - 1e-9)))
    c = np.cumsum(np.vstack([np.zeros((1, s.shape[1]), dtype=np.int64), s]), axis=0)
    span = c[w:] - c[:-w] if c.shape[0] > w else c[-1:] - c[:1]
    return int(span.max()) if span.size else 0


def run_hours(running: npt.ArrayLike, step_s: float) -> FloatArray:
    """Run hours per pump [h] of a log (N, P)."""
    return np.asarray(np.asarray(running, dtype=bool).sum(axis=0) * step_s / 3600.0, dtype=float)
