"""Read-only access to the transition log (``wetwell.service.log``) for the dashboard.

The log is opened with a ``file:…?mode=ro`` URI and ``PRAGMA query_only``: the dashboard
cannot write to it, whatever its code does. WAL mode (set by the service) lets this reader
see every committed step while the service keeps appending, without blocking it.

Every query is bounded by the primary key ``step``: the log has no index on ``time_utc``
(its schema belongs to the service), so a time is turned into a step by a binary search
over ``step`` — about 18 primary-key look-ups on a year of 2-min steps. That relies on
``time_utc`` not decreasing with ``step``, true of a log written by one service on one clock.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np

from wetwell.config import Station
from wetwell.errors import DataError
from wetwell.evaluate.kpis import alarm_events, pump_starts

MAX_POINTS = 1000  # points per series sent to the browser; wider windows are sampled


def parse_utc(text: str) -> datetime:
    """A log timestamp (``2026-12-17T13:30:00.123Z``) or any ISO 8601 time → aware UTC datetime."""
    t = datetime.fromisoformat(text.replace("Z", "+00:00"))
    return t.replace(tzinfo=UTC) if t.tzinfo is None else t.astimezone(UTC)


def iso_utc(t: datetime) -> str:
    """The log's own timestamp format, so string comparison orders like time."""
    return t.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{t.microsecond // 1000:03d}Z"


@dataclass(frozen=True)
class RunInfo:
    run_id: int
    started_utc: str
    first_step: int
    policy: str
    shadow: bool
    endpoint: str
    config: dict[str, Any]

    @property
    def speedup(self) -> float:
        return float(self.config.get("speedup", 1.0) or 1.0)


def _finite_or_none(x: Any) -> float | None:
    if x is None:
        return None
    f = float(x)
    return f if math.isfinite(f) else None


class LogReader:
    """Queries of one transition log, all bounded by ``step`` ranges.

    ``station`` gives the levels and pump count the figures need; it must be the station
    the log was written for (checked against each run's ``config_json``).
    """

    def __init__(self, path: str | Path, station: Station) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise DataError(
                f"--log {self.path}: no such file; give the SQLite log `wetwell control run --log` writes"
            )
        self.station = station
        uri = f"file:{quote(str(self.path.resolve()))}?mode=ro"
        try:
            self._db = sqlite3.connect(uri, uri=True, check_same_thread=False, timeout=5.0)
            self._db.execute("PRAGMA query_only=ON")
            tables = {r[0] for r in self._db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        except sqlite3.DatabaseError as err:
            raise DataError(f"--log {self.path}: not a readable SQLite file ({err})") from None
        missing = {"meta", "runs", "transitions", "events"} - tables
        if missing:
            raise DataError(
                f"--log {self.path}: tables {sorted(missing)} missing; this is not a wetwell transition log"
            )
        self._db.row_factory = sqlite3.Row
        self._lock = threading.Lock()
        self._runs: dict[int, RunInfo] = {}
        self._summary_cache: tuple[int, dict[str, Any]] | None = None
        self._tail = _Tail()
        self.check_station()

    def close(self) -> None:
        self._db.close()

    # ------------------------------------------------------------------ basics
    def _q(self, sql: str, args: tuple[Any, ...] = ()) -> list[sqlite3.Row]:
        with self._lock:
            return list(self._db.execute(sql, args))

    def runs(self) -> dict[int, RunInfo]:
        """Every run, cached (runs are only ever appended); each new one checked against the station."""
        last = max(self._runs) if self._runs else 0
        for r in self._q("SELECT * FROM runs WHERE run_id > ? ORDER BY run_id", (last,)):
            run = RunInfo(
                int(r["run_id"]),
                r["started_utc"],
                int(r["first_step"]),
                r["policy"],
                bool(r["shadow"]),
                r["endpoint"],
                json.loads(r["config_json"]),
            )
            self._check_station(run)
            self._runs[run.run_id] = run
        return self._runs

    def check_station(self) -> None:
        """Refuse a log written for another pump count or step."""
        self.runs()

    def _check_station(self, run: RunInfo) -> None:
        st = self.station
        n, step_s = run.config.get("n_pumps"), run.config.get("step_s")
        if (n is not None and int(n) != st.n_pumps) or (step_s is not None and float(step_s) != st.step_s):
            raise DataError(
                f"--log {self.path}: run {run.run_id} logged station {run.config.get('station')!r} "
                f"with {n} pumps at {step_s} s steps, but --station {st.name!r} has {st.n_pumps} "
                f"pumps at {st.step_s:g} s; give the station file the service ran with"
            )

    def bounds(self) -> tuple[int, int] | None:
        """(first step, last step), None for an empty log."""
        # Two queries: SQLite answers MIN and MAX from the primary key only when asked apart.
        a = self._q("SELECT MIN(step) FROM transitions")[0][0]
        b = self._q("SELECT MAX(step) FROM transitions")[0][0]
        return None if a is None else (int(a), int(b))

    def step_at(self, t: str, bounds: tuple[int, int] | None = None) -> int | None:
        """The first step whose ``time_utc`` ≥ ``t`` (ISO, the log's format); None if none is.

        Binary search over the primary key (see the module docstring).
        """
        b = bounds or self.bounds()
        if b is None:
            return None
        lo, hi = b
        found: int | None = None
        while lo <= hi:
            mid = (lo + hi) // 2
            row = self._q(
                "SELECT step, time_utc FROM transitions WHERE step BETWEEN ? AND ? ORDER BY step LIMIT 1",
                (mid, hi),
            )
            if not row:
                hi = mid - 1
                continue
            s, ts = int(row[0][0]), row[0][1]
            if ts >= t:
                found, hi = s, mid - 1  # no row in [mid, s): s is the best in [mid, hi]
            else:
                lo = s + 1
        return found

    # ------------------------------------------------------------------ now
    def latest(self, n_overrides: int = 10) -> dict[str, Any] | None:
        """The last step with everything the "now" panel shows; None for an empty log."""
        rows = self._q("SELECT * FROM transitions ORDER BY step DESC LIMIT 1")
        if not rows:
            return None
        r = rows[0]
        run = self.runs().get(int(r["run_id"])) or self.runs()[max(self.runs())]
        state = json.loads(r["state_json"])
        raw = json.loads(r["raw_json"])
        now_s = datetime.now(UTC).timestamp()
        ages = [now_s - v["source_time_s"] for v in raw.values() if v.get("source_time_s") is not None]
        invalid = {k: v["invalid"] for k, v in raw.items() if "invalid" in v}
        step = int(r["step"])
        overrides = self.overrides(n_overrides)
        forecast = state.get("forecast_m3h")
        first = self._q("SELECT time_utc FROM transitions ORDER BY step LIMIT 1")[0][0]
        return {
            "step": step,
            "first_time_utc": first,
            "run_id": int(r["run_id"]),
            "time_utc": r["time_utc"],
            "age_s": now_s - parse_utc(r["time_utc"]).timestamp(),
            "oldest_reading_age_s": max(ages) if ages else None,
            "level_m": _finite_or_none(r["level_m"]),
            "inflow_m3h": _finite_or_none(r["inflow_m3h"]),
            "total_power_kw": _finite_or_none(r["total_power_kw"]),
            "online": state.get("online"),
            "power_kw": state.get("power_kw"),
            "freq_hz": state.get("freq_hz"),
            "forecast_m3h": forecast,
            "forecast_step_s": self.station.step_s / run.speedup,
            "proposed": json.loads(r["proposed_json"]) if r["proposed_json"] else None,
            "written": json.loads(r["written_json"]) if r["written_json"] else None,
            "fallback": bool(r["fallback"]),
            "reason": r["reason"],
            "connected": bool(raw) and "connection_lost" not in r["reason"] and "watchdog" not in r["reason"],
            "invalid": invalid,
            "policy": run.policy,
            "shadow": run.shadow,
            "endpoint": run.endpoint,
            "speedup": run.speedup,
            "in_charge": "fallback (rules)" if r["fallback"] else run.policy,
            "overrides": overrides,
            "act_ms": _finite_or_none(r["act_ms"]),
            "cycle_ms": _finite_or_none(r["cycle_ms"]),
        }

    # ------------------------------------------------------------------ history
    def window(self, start: str, end: str, max_points: int = MAX_POINTS) -> dict[str, Any]:
        """Level, intake, power and fallback between two times [ISO].

        Every step when the window holds at most ``max_points``; else every ``bucket_steps``-th
        step (sampled, not averaged: a shorter excursion between two samples is not drawn,
        zoom in to see every step). The cost is bounded by ``max_points`` row reads whatever
        the window.
        """
        cols = ["step", "time_utc", "level_m", "inflow_m3h", "total_power_kw", "fallback"]
        empty: dict[str, Any] = {"bucket_steps": 1, **{c: [] for c in cols}}
        b = self.bounds()
        if b is None or end < start:
            return empty
        a = self.step_at(start, b)
        if a is None:
            return empty
        z = self.step_at(end, b)
        z = b[1] if z is None else z
        if z > a:  # the row at z is the first one at or after `end`: keep it only if exactly at end
            zt = self._q("SELECT time_utc FROM transitions WHERE step = ?", (z,))
            if zt and zt[0][0] > end:
                z -= 1
        if z < a:
            return empty
        stride = max(1, math.ceil((z - a + 1) / max_points))
        sel = "t.step, t.time_utc, t.level_m, t.inflow_m3h, t.total_power_kw, t.fallback"
        if stride == 1:
            rows = self._q(
                f"SELECT {sel} FROM transitions t WHERE t.step BETWEEN ? AND ? ORDER BY t.step", (a, z)
            )
        else:
            # Every stride-th step by primary-key look-ups: a scan would read every row's JSON
            # (about 4 kB a row: a year is a gigabyte), a look-up reads one row.
            rows = self._q(
                f"WITH RECURSIVE s(x) AS (SELECT ? UNION ALL SELECT x + ? FROM s WHERE x + ? <= ?) "
                f"SELECT {sel} FROM s JOIN transitions t ON t.step = s.x ORDER BY t.step",
                (a, stride, stride, z),
            )
        out: dict[str, Any] = {c: [r[c] for r in rows] for c in cols}
        out["bucket_steps"] = stride
        return out

    def recent(self, hours: float) -> dict[str, Any]:
        """The window of the last ``hours`` before the last logged step."""
        last = self._q("SELECT time_utc FROM transitions ORDER BY step DESC LIMIT 1")
        if not last:
            return self.window("", "")
        end = parse_utc(last[0][0])
        return self.window(iso_utc(end - timedelta(hours=hours)), last[0][0])

    def events(self, limit: int = 50, before_id: int | None = None) -> list[dict[str, Any]]:
        """The newest service events (primary key order)."""
        rows = self._q(
            "SELECT * FROM events WHERE event_id < ? ORDER BY event_id DESC LIMIT ?",
            (before_id if before_id is not None else 2**62, limit),
        )
        return [dict(r) for r in rows]

    # ------------------------------------------------------------------ today / week
    def _refresh_tail(self) -> _Tail:
        """Bring the in-memory copy of the last 7 days up to the last committed step.

        The log is append-only, so only new rows are read (usually one per step); the first
        call reads the week once. Rows older than 7 days before the last one are dropped.
        """
        b = self.bounds()
        tail = self._tail
        if b is None:
            return tail
        if tail.last_step >= b[1]:
            return tail
        last_t = parse_utc(self._q("SELECT time_utc FROM transitions WHERE step = ?", (b[1],))[0][0])
        week0 = iso_utc(last_t - timedelta(days=TAIL_DAYS))
        first = max(tail.last_step + 1, self.step_at(week0, b) or b[0])
        n = self.station.n_pumps
        pumps = ", ".join(f"json_extract(state_json, '$.power_kw[{i}]')" for i in range(n))
        rows = self._q(
            f"SELECT step, time_utc, level_m, total_power_kw, fallback, reason, "
            f"json_extract(raw_json, '$.outflow_m3h.value'), {pumps} "
            f"FROM transitions WHERE step BETWEEN ? AND ? ORDER BY step",
            (first, b[1]),
        )
        tail.extend(rows, n)
        tail.trim(week0)
        return tail

    def overrides(self, limit: int = 10) -> list[dict[str, Any]]:
        """The newest steps of the last 7 days with a supervisor reason (fallback or limit)."""
        tail = self._refresh_tail()
        out = []
        for k in range(len(tail.step) - 1, -1, -1):
            if tail.reason[k]:
                out.append(
                    {
                        "step": tail.step[k],
                        "time_utc": tail.time_utc[k],
                        "fallback": bool(tail.fallback[k]),
                        "reason": tail.reason[k],
                    }
                )
                if len(out) >= limit:
                    break
        return out

    def summary(self) -> dict[str, Any]:
        """Figures of the last UTC day and the last 7 days, per pump and in total.

        With the evaluation's own definitions (``wetwell.evaluate.kpis``): a pump start is a
        step with power after one without; an alarm record is a level above
        ``levels.alarm_m``. Energy is Σ power × step; kWh/m³ divides by the logged outflow.
        """
        tail = self._refresh_tail()
        if not tail.step:
            return {"periods": []}
        if self._summary_cache is not None and self._summary_cache[0] == tail.last_step:
            return self._summary_cache[1]
        last_t = parse_utc(tail.time_utc[-1])
        day0 = iso_utc(last_t.replace(hour=0, minute=0, second=0, microsecond=0))
        week0 = iso_utc(last_t - timedelta(days=TAIL_DAYS))
        times = np.array(tail.time_utc)
        level = np.array(tail.level_m, dtype=float)
        total = np.array(tail.power_kw, dtype=float)
        outflow = np.array(tail.outflow_m3h, dtype=float)
        fallback = np.array(tail.fallback, dtype=bool)
        power_all = np.array(tail.pump_kw, dtype=float).reshape(len(tail.step), self.station.n_pumps)
        dt_h = self.station.step_s / 3600.0
        lv = self.station.levels
        periods = []
        for name, since in (("today (UTC)", day0), ("last 7 days", week0)):
            m = times >= since
            k = int(m.sum())
            power = np.column_stack([_hold(power_all[m, i]) for i in range(power_all.shape[1])])
            lvl, fb = level[m], fallback[m]
            energy_kwh = float(np.nansum(total[m]) * dt_h)
            pumped_m3 = float(np.nansum(outflow[m]) * dt_h)
            starts = [pump_starts(power[:, i]) for i in range(power.shape[1])]
            periods.append(
                {
                    "period": name,
                    "since_utc": since,
                    "steps": k,
                    "hours": k * dt_h,
                    "energy_kwh": energy_kwh,
                    "kwh_per_m3": energy_kwh / pumped_m3 if pumped_m3 > 0 else None,
                    "alarm_records": int(np.count_nonzero(lvl > lv.alarm_m)),
                    "alarm_events": alarm_events(lvl[np.isfinite(lvl)], lv.alarm_m),
                    "overflow_records": int(np.count_nonzero(lvl >= lv.overflow_m)),
                    "fallback_steps": int(fb.sum()),
                    "takeovers": int(fb[0]) + int(np.count_nonzero(fb[1:] & ~fb[:-1])) if k else 0,
                    "starts": int(sum(starts)),
                    "starts_per_day": sum(starts) / max(k * dt_h / 24.0, 1e-9),
                    "pump_starts": starts,
                    "pump_run_h": [
                        float(np.count_nonzero(power[:, i] > 0) * dt_h) for i in range(power.shape[1])
                    ],
                }
            )
        out = {"periods": periods, "last_step": tail.last_step}
        self._summary_cache = (tail.last_step, out)
        return out


TAIL_DAYS = 7


@dataclass
class _Tail:
    """The last days of the log, column by column (only what the summary and overrides read)."""

    last_step: int = -1
    step: list[int] = field(default_factory=list)
    time_utc: list[str] = field(default_factory=list)
    level_m: list[float] = field(default_factory=list)
    power_kw: list[float] = field(default_factory=list)
    fallback: list[int] = field(default_factory=list)
    reason: list[str] = field(default_factory=list)
    outflow_m3h: list[float] = field(default_factory=list)
    pump_kw: list[float] = field(default_factory=list)  # n_pumps per step, flat

    def extend(self, rows: list[sqlite3.Row], n_pumps: int) -> None:
        nan = float("nan")
        for r in rows:
            self.step.append(int(r[0]))
            self.time_utc.append(r[1])
            self.level_m.append(nan if r[2] is None else float(r[2]))
            self.power_kw.append(nan if r[3] is None else float(r[3]))
            self.fallback.append(int(r[4]))
            self.reason.append(r[5])
            self.outflow_m3h.append(nan if r[6] is None else float(r[6]))
            self.pump_kw.extend(nan if r[7 + i] is None else float(r[7 + i]) for i in range(n_pumps))
        if rows:
            self.last_step = int(rows[-1][0])
        self._n = n_pumps

    def trim(self, since: str) -> None:
        k = 0
        while k < len(self.time_utc) and self.time_utc[k] < since:
            k += 1
        if k:
            for name in ("step", "time_utc", "level_m", "power_kw", "fallback", "reason", "outflow_m3h"):
                del getattr(self, name)[:k]
            del self.pump_kw[: k * self._n]


def _hold(x: np.ndarray) -> np.ndarray:
    """Forward-fill NaN (unread steps hold the pump's last known power; leading NaN → 0)."""
    ok = np.isfinite(x)
    if ok.all():
        return x
    idx = np.where(ok, np.arange(x.size), 0)
    np.maximum.accumulate(idx, out=idx)
    out = x[idx]
    out[~np.isfinite(out)] = 0.0
    return out
