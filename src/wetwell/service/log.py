"""The transition log: one SQLite row per control step, committed before the next step.

The database is in WAL mode with ``synchronous=FULL``: each step is one transaction, and a
committed step survives a ``kill -9`` of the service (and a power cut). A restarted service
opens the same file and continues the step numbering (:attr:`TransitionLog.next_step`).
Any SQLite client reads it; the schema is in ``docs/service.md`` and in :data:`SCHEMA`.

One writer: the constructor takes an exclusive lock on ``<log>.lock`` (:mod:`wetwell.service.lock`)
before it opens the database, so a second service on the same log stops there, naming the
holder's PID, before it connects to the station. Every write is a ``BEGIN IMMEDIATE``
transaction, which takes SQLite's write lock at its start: a writer that got past the file
lock (a log on a network share) fails at its first step instead of interleaving rows.

Row ``t`` holds the state read at step ``t``, the action decided on it, and the reward terms
of that state (DIGEST §6: ``r_level`` = +3 inside [band_low_m, band_high_m] else −600,
``r_power`` = −ΣP / P_installed). The reward of action ``t`` is therefore on row ``t + 1``;
the view ``sars`` pairs them into (state, action, reward, next state).
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wetwell.config import Station
from wetwell.reward import Reward, StepOutcome
from wetwell.service.lock import WriterLock, log_lock_path

SCHEMA_VERSION = 1

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (
    key   TEXT PRIMARY KEY,
    value TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS runs (
    run_id      INTEGER PRIMARY KEY,
    started_utc TEXT NOT NULL,
    first_step  INTEGER NOT NULL,
    policy      TEXT NOT NULL,
    shadow      INTEGER NOT NULL,
    endpoint    TEXT NOT NULL,
    config_json TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS transitions (
    step           INTEGER PRIMARY KEY,
    run_id         INTEGER NOT NULL REFERENCES runs(run_id),
    time_utc       TEXT NOT NULL,
    level_m        REAL,
    inflow_m3h     REAL,
    total_power_kw REAL,
    raw_json       TEXT NOT NULL,
    state_json     TEXT NOT NULL,
    proposed_json  TEXT,
    written_json   TEXT,
    wrote          INTEGER NOT NULL,
    fallback       INTEGER NOT NULL,
    reason         TEXT NOT NULL,
    r_level        REAL,
    r_power        REAL,
    reward         REAL,
    act_ms         REAL,
    cycle_ms       REAL
);
CREATE TABLE IF NOT EXISTS events (
    event_id INTEGER PRIMARY KEY,
    time_utc TEXT NOT NULL,
    run_id   INTEGER,
    step     INTEGER,
    kind     TEXT NOT NULL,
    detail   TEXT NOT NULL
);
CREATE VIEW IF NOT EXISTS sars AS
    SELECT a.step AS step, a.state_json AS state_json,
           COALESCE(a.written_json, a.proposed_json) AS action_json,
           b.reward AS reward, b.r_level AS r_level, b.r_power AS r_power,
           b.state_json AS next_state_json, a.fallback AS fallback
    FROM transitions a JOIN transitions b ON b.step = a.step + 1;
"""


def reward_terms(
    level_m: float,
    power_kw: np.ndarray,
    station: Station,
    reward: Reward | None = None,
    started: int = 0,
    price_per_kwh: float | None = None,
) -> tuple[float, float, float]:
    """(r_level, r_power, reward) of one state (DIGEST §6).

    ``reward``: the :class:`wetwell.reward.Reward` the running policy was trained with
    (:func:`wetwell.reward.load_reward`), by default the paper's; ``started``: pumps started
    on this step (its start price); ``price_per_kwh``: the step's energy price, which a reward
    of ``objective: cost`` (or with ``c_price``) weighs (None: NaN reward for such a one).
    ``r_level`` is R+ or R−, ``r_power`` = −ΣP / P_installed, both unweighted; ``reward`` is
    the weighted sum. NaN where the level is NaN.
    """
    rw = reward if reward is not None else Reward.for_station(station)
    total_kw = float(np.sum(power_kw))
    r_power = -total_kw / rw.installed_power_kw
    if not math.isfinite(level_m):
        return float("nan"), r_power, float("nan")
    r_level = rw.weights.r_plus if bool(rw.in_band(level_m)) else rw.weights.r_minus
    if price_per_kwh is None and rw.weights.objective == "cost":
        return float(r_level), r_power, float("nan")  # no price, no cost to weigh
    price = None if price_per_kwh is None else np.array([float(price_per_kwh)])
    energy = np.array([total_kw * station.step_s / 3600.0])
    step = StepOutcome(np.array([level_m]), np.array([total_kw]), np.array([started]), energy, price)
    return float(r_level), r_power, float(rw(step)[0])


def utc_iso(t_s: float | None = None) -> str:
    """ISO 8601 UTC with milliseconds for a Unix time [s] (now when None)."""
    t = time.time() if t_s is None else t_s
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(t)) + f".{int((t % 1) * 1000):03d}Z"


def _plain(obj: Any) -> Any:
    """JSON-ready copy: arrays to lists, NaN/inf to None (JSON has no NaN)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _json(obj: Any) -> str:
    return json.dumps(_plain(obj), allow_nan=False)


@dataclass(frozen=True)
class StepRecord:
    """Everything logged for one step (see the ``transitions`` table)."""

    step: int
    time_s: float
    level_m: float | None
    inflow_m3h: float | None
    total_power_kw: float | None
    raw: dict[str, Any]
    state: dict[str, Any]
    proposed: dict[str, Any] | None
    written: dict[str, Any] | None
    fallback: bool
    reason: str
    r_level: float | None
    r_power: float | None
    reward: float | None
    act_ms: float | None
    cycle_ms: float | None


class TransitionLog:
    """Append-only SQLite log of control steps and service events."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._locks = [
            WriterLock(
                log_lock_path(self.path),
                f"transition log {self.path}",
                "Stop that service first (SIGTERM), or give this one another --log",
                note=f"writes {self.path}",
            )
        ]
        try:
            # isolation_level=None: we issue BEGIN/COMMIT ourselves, one transaction per step.
            self._db = sqlite3.connect(str(self.path), isolation_level=None, timeout=10.0)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(SCHEMA)
            self._db.execute(
                "INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),)
            )
            found = self._db.execute("SELECT value FROM meta WHERE key='schema_version'").fetchone()[0]
            if int(found) != SCHEMA_VERSION:
                raise RuntimeError(
                    f"{self.path}: log schema version {found}, this service writes {SCHEMA_VERSION}"
                )
        except BaseException:
            for lock in self._locks:
                lock.release()
            raise
        self.run_id: int | None = None
        self.next_step = self.last_step() + 1

    def last_step(self) -> int:
        """The last committed step, −1 for an empty log."""
        row = self._db.execute("SELECT MAX(step) FROM transitions").fetchone()
        return -1 if row[0] is None else int(row[0])

    def hold(self, lock: WriterLock) -> None:
        """Keep ``lock`` until :meth:`close` (the station's writer lock)."""
        self._locks.append(lock)

    def written_count(self, run_id: int | None = None) -> tuple[int, int]:
        """(steps logged, steps whose set-points were written) in run ``run_id`` (default: this run)."""
        run = self.run_id if run_id is None else run_id
        row = self._db.execute(
            "SELECT COUNT(*), COALESCE(SUM(wrote), 0) FROM transitions WHERE run_id = ?", (run,)
        ).fetchone()
        return int(row[0]), int(row[1])

    def start_run(self, *, policy: str, shadow: bool, endpoint: str, config: dict[str, Any]) -> int:
        with self._tx():
            self.next_step = self.last_step() + 1  # read under the write lock
            cur = self._db.execute(
                "INSERT INTO runs(started_utc, first_step, policy, shadow, endpoint, config_json) "
                "VALUES (?, ?, ?, ?, ?, ?)",
                (utc_iso(), self.next_step, policy, int(shadow), endpoint, _json(config)),
            )
        self.run_id = int(cur.lastrowid or 0)
        self.event("start", f"run {self.run_id} resumes at step {self.next_step}")
        return self.run_id

    def append(self, rec: StepRecord) -> None:
        """Commit one step; its number must be :attr:`next_step`."""
        if rec.step != self.next_step:
            raise ValueError(f"step {rec.step} logged out of order; the log expects {self.next_step}")
        with self._tx():
            self._db.execute(
                "INSERT INTO transitions(step, run_id, time_utc, level_m, inflow_m3h, total_power_kw, "
                "raw_json, state_json, proposed_json, written_json, wrote, fallback, reason, "
                "r_level, r_power, reward, act_ms, cycle_ms) "
                "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    rec.step,
                    self.run_id,
                    utc_iso(rec.time_s),
                    _finite(rec.level_m),
                    _finite(rec.inflow_m3h),
                    _finite(rec.total_power_kw),
                    _json(rec.raw),
                    _json(rec.state),
                    None if rec.proposed is None else _json(rec.proposed),
                    None if rec.written is None else _json(rec.written),
                    int(rec.written is not None),
                    int(rec.fallback),
                    rec.reason,
                    _finite(rec.r_level),
                    _finite(rec.r_power),
                    _finite(rec.reward),
                    _finite(rec.act_ms),
                    _finite(rec.cycle_ms),
                ),
            )
        self.next_step += 1

    def event(self, kind: str, detail: str, step: int | None = None) -> None:
        with self._tx():
            self._db.execute(
                "INSERT INTO events(time_utc, run_id, step, kind, detail) VALUES (?, ?, ?, ?, ?)",
                (utc_iso(), self.run_id, step, kind, detail),
            )

    def close(self) -> None:
        self._db.close()
        for lock in self._locks:
            lock.release()

    def _tx(self) -> _Transaction:
        return _Transaction(self._db)


class _Transaction:
    def __init__(self, db: sqlite3.Connection) -> None:
        self._db = db

    def __enter__(self) -> None:
        self._db.execute("BEGIN IMMEDIATE")

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        self._db.execute("ROLLBACK" if exc_type is not None else "COMMIT")


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)
