"""The intake history that fills the rolling forecast window at start (no day of rules first).

A forecaster needs the last ``history_steps`` intake values (a day and a bit at 2-min steps)
before it can issue a forecast. Instead of running that long on the rules, the service
fills its window at start from, in this order:

1. **its own transition log**, when it restarts: the intake of the last logged steps
   (``state_json.inflow_m3h``, the value the window held) at their station times;
2. **a history export** (``wetwell control run --history FILE``): the station's own SCADA
   format read through the ingest's column map, range and stuck checks, and resampled to
   the control grid exactly as ``wetwell ingest`` does (the canonical record, such as
   ``history.parquet``, is read the same way: its columns map to themselves).

A source is used only when it *joins* the service's first step: its last value lies at
most ``scada.gap_tolerance_s`` before it (the hold the ingest also bridges; the missing
steps then hold the last value). :func:`fill_window` says what it found and from where.
"""

from __future__ import annotations

import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]
_NS = 1_000_000_000


@dataclass(frozen=True)
class History:
    """Intake values on the control grid, oldest first, and the station time of each [UTC]."""

    inflow_m3h: FloatArray
    times: pd.DatetimeIndex
    source: str

    @property
    def end(self) -> pd.Timestamp:
        return pd.Timestamp(self.times[-1])


def read_history_file(path: str | Path, station: Station) -> History:
    """The intake of a SCADA export on the control grid (the ingest's reading, checks, resampling)."""
    from wetwell.data.columns import map_columns, parse_timestamps
    from wetwell.data.ingest import read_table
    from wetwell.data.quality import quality_mask
    from wetwell.data.resample import resample_time_weighted

    frame, source = read_table(path)
    ts_col = station.scada.timestamp.column
    from wetwell.data.columns import find_column

    column = find_column(frame, ts_col)
    if column is None:
        raise DataError(
            f"--history {path}: no timestamp column {ts_col!r}; columns: {', '.join(map(str, frame.columns))}. "
            "Give the station's SCADA export (scada.timestamp.column in the station file) or its canonical record"
        )
    times = parse_timestamps(frame[column], station.scada.timestamp, source)
    mapped = map_columns(frame, station, source)
    keep = np.ones(len(frame), dtype=bool)
    for mask in times.dropped.values():
        keep &= ~mask
    order = np.flatnonzero(keep)
    order = order[np.argsort(times.utc_ns[order], kind="stable")]
    t_ns = times.utc_ns[order]
    last = np.ones(t_ns.size, dtype=bool)
    last[:-1] = t_ns[1:] != t_ns[:-1]  # duplicate times: keep the last record, as ingest does
    order, t_ns = order[last], t_ns[last]
    if order.size < 2:
        raise DataError(f"--history {path}: fewer than 2 records with a usable timestamp")
    values = {k: v[order] for k, v in mapped.values.items()}
    unparsable = {k: v[order] for k, v in mapped.unparsable.items()}
    times_s = (t_ns - t_ns[0]) / _NS
    cleaned, _ = quality_mask(times_s, values, unparsable, mapped.sources, station)
    res = resample_time_weighted(
        t_ns, {"inflow_m3h": cleaned["inflow_m3h"]}, station.step_s, station.scada.gap_tolerance_s
    )
    grid_t = pd.DatetimeIndex(res.timestamps_ns.astype("datetime64[ns]")).tz_localize("UTC")
    q = np.asarray(res.means["inflow_m3h"], dtype=float)
    return History(q, grid_t, f"history file {path}")


def read_log_history(path: str | Path, station: Station, n: int) -> History | None:
    """The intake of the last ``n`` steps of a transition log, or None when it has none.

    Station times come from ``state_json.station_time`` (written since this field exists);
    older rows are placed one control step apart before the last row's wall time.
    """
    p = Path(path)
    if not p.is_file():
        return None
    db = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
    try:
        rows = db.execute(
            "SELECT step, time_utc, state_json FROM transitions ORDER BY step DESC LIMIT ?", (int(n),)
        ).fetchall()
    except sqlite3.DatabaseError:
        return None  # an empty, new log: the schema is created by TransitionLog
    finally:
        db.close()
    if not rows:
        return None
    rows.reverse()
    q = np.full(len(rows), np.nan)
    stamps: list[pd.Timestamp | None] = []
    for k, (_, _, state_json) in enumerate(rows):
        state = json.loads(state_json) if state_json else {}
        value = state.get("inflow_m3h")
        if value is not None:
            q[k] = float(value)
        st = state.get("station_time")
        stamps.append(pd.Timestamp(st) if st else None)
    end = stamps[-1] if stamps[-1] is not None else pd.Timestamp(rows[-1][1])
    end = end.tz_localize("UTC") if end.tzinfo is None else end.tz_convert("UTC")
    step = pd.Timedelta(seconds=station.step_s)
    times = pd.DatetimeIndex([end - (len(rows) - 1 - k) * step for k in range(len(rows))])
    return History(q, times, f"transition log {p}")


def log_resume_time(path: str | Path, station: Station, speedup: float, now_s: float) -> pd.Timestamp | None:
    """Station time of the first step of a restarted service: the log's last station time plus
    the wall time since its last row scaled by ``speedup`` (at least one step), on the grid."""
    p = Path(path)
    if not p.is_file():
        return None
    db = sqlite3.connect(f"file:{p}?mode=ro", uri=True)
    try:
        row = db.execute("SELECT time_utc, state_json FROM transitions ORDER BY step DESC LIMIT 1").fetchone()
    except sqlite3.DatabaseError:
        return None
    finally:
        db.close()
    if row is None:
        return None
    state = json.loads(row[1]) if row[1] else {}
    if not state.get("station_time"):
        return None
    last = pd.Timestamp(state["station_time"])
    last = last.tz_localize("UTC") if last.tzinfo is None else last.tz_convert("UTC")
    wall_last = pd.Timestamp(row[0]).timestamp()
    steps = max(1, int(round((now_s - wall_last) * speedup / station.step_s)))
    return last + pd.Timedelta(seconds=steps * station.step_s)


def join(history: History, start: pd.Timestamp, station: Station) -> tuple[FloatArray | None, str]:
    """The history's values up to the step before ``start``, or None when it does not join.

    Values at or after ``start`` are dropped; a gap of at most ``scada.gap_tolerance_s``
    between the history's end and ``start`` holds the last value (as resampling does).
    """
    step_s = station.step_s
    before = history.times < start
    values, times = history.inflow_m3h[before], history.times[before]
    if values.size == 0:
        return None, f"{history.source} starts after the service's first step {start}"
    gap_s = (start - pd.Timestamp(times[-1])).total_seconds() - step_s
    if gap_s > station.scada.gap_tolerance_s:
        return None, (
            f"{history.source} ends {gap_s / 3600:.1f} h before the service's first step {start}, "
            f"more than scada.gap_tolerance_s = {station.scada.gap_tolerance_s:g} s; not used"
        )
    missing = int(round(gap_s / step_s))
    if missing > 0:
        values = np.concatenate([values, np.full(missing, values[-1])])
    note = f"{history.source}, up to {pd.Timestamp(times[-1])}"
    if missing > 0:
        note += f" (+{missing} held steps to {start})"
    return values, note


def fill_window(
    sources: list[History], start: pd.Timestamp, station: Station, need: int
) -> tuple[FloatArray, str]:
    """The values (oldest first, at most ``need``) for the rolling window, and what they are.

    The first source that joins ``start`` is used; an earlier source joining the first one's
    beginning fills what it lacks (a short log after a long export).
    """
    notes: list[str] = []
    for k, src in enumerate(sources):
        values, note = join(src, start, station)
        if values is None:
            notes.append(note)
            continue
        values = values[-need:]
        for older in sources[k + 1 :]:
            if values.size >= need:
                break
            first = start - pd.Timedelta(seconds=values.size * station.step_s)
            more, more_note = join(older, first, station)
            if more is not None:
                values = np.concatenate([more, values])[-need:]
                note += f"; before it {more_note}"
        finite = int(np.isfinite(values).sum())
        head = f"{values.size}/{need} steps of intake history"
        if finite < values.size:
            head += f" ({values.size - finite} missing)"
        return values, f"{head} from {note}"
    tail = "; ".join(notes) or "no history given (--history FILE) and no transition log to resume"
    return np.empty(0), f"0/{need} steps of intake history: {tail}; the rules run until the window fills"
