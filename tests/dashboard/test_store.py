"""The log reader against independent references: brute-force search, direct sums over rows."""

from __future__ import annotations

import json
import sqlite3
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest

from wetwell.config import Station
from wetwell.dashboard.store import LogReader, iso_utc, parse_utc
from wetwell.dashboard.synthetic import write_synthetic_log
from wetwell.errors import DataError

N = 3000  # a bit over 4 days of 2-min steps


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory, station: Station) -> Path:
    p = tmp_path_factory.mktemp("store") / "log.sqlite"
    write_synthetic_log(p, station, N, np.random.default_rng(3), fallback_every=97)
    # Holes in the numbering (not written by the service, but the reader must not rely on it).
    con = sqlite3.connect(p)
    con.execute("DELETE FROM transitions WHERE step BETWEEN 1000 AND 1010 OR step = 2500")
    con.commit()
    con.close()
    return p


def all_rows(p: Path) -> list[sqlite3.Row]:
    con = sqlite3.connect(p)
    con.row_factory = sqlite3.Row
    try:
        return list(con.execute("SELECT * FROM transitions ORDER BY step"))
    finally:
        con.close()


def test_step_at_matches_brute_force(log: Path, station: Station) -> None:
    r = LogReader(log, station)
    got = all_rows(log)
    times = [row["time_utc"] for row in got]
    rng = np.random.default_rng(0)
    probes = [times[0], times[-1], "2000-01-01T00:00:00.000Z", "2100-01-01T00:00:00.000Z"]
    probes += [times[i] for i in rng.integers(0, len(times), 30)]
    # Between two rows, and inside the hole of the numbering.
    probes += [
        iso_utc(parse_utc(times[i]).replace(microsecond=500_000)) for i in rng.integers(0, len(times), 30)
    ]
    probes += [
        times[995][:-5] + "59.999Z",
        iso_utc(parse_utc(times[998]) + (parse_utc(times[999]) - parse_utc(times[998])) * 3),
    ]
    for t in probes:
        want = next((row["step"] for row in got if row["time_utc"] >= t), None)
        assert r.step_at(t) == want, t


def test_window_every_step_and_sampled(log: Path, station: Station) -> None:
    r = LogReader(log, station)
    got = all_rows(log)
    a, b = got[100]["time_utc"], got[400]["time_utc"]
    w = r.window(a, b)
    want = [row for row in got if a <= row["time_utc"] <= b]
    assert w["bucket_steps"] == 1
    assert w["step"] == [row["step"] for row in want]
    assert w["level_m"] == [row["level_m"] for row in want]
    assert w["fallback"] == [row["fallback"] for row in want]
    # The whole log: sampled, bounded, every sample a real row at the stride.
    full = r.window(got[0]["time_utc"], got[-1]["time_utc"], max_points=200)
    assert full["bucket_steps"] == int(np.ceil(N / 200))
    assert len(full["step"]) <= 200
    by_step = {row["step"]: row for row in got}
    for s, lv in zip(full["step"], full["level_m"], strict=True):
        assert s % full["bucket_steps"] == 0 and by_step[s]["level_m"] == lv
    assert r.window(b, a)["step"] == []  # end before start


def test_summary_against_direct_counts(log: Path, station: Station) -> None:
    r = LogReader(log, station)
    got = all_rows(log)
    s = r.summary()
    day, week = s["periods"]
    last = parse_utc(got[-1]["time_utc"])
    day0 = iso_utc(last.replace(hour=0, minute=0, second=0, microsecond=0))
    sel = [row for row in got if row["time_utc"] >= day0]
    dt_h = station.step_s / 3600
    assert day["steps"] == len(sel)
    assert day["energy_kwh"] == pytest.approx(sum(row["total_power_kw"] for row in sel) * dt_h)
    assert day["alarm_records"] == sum(row["level_m"] > station.levels.alarm_m for row in sel)
    assert day["fallback_steps"] == sum(row["fallback"] for row in sel)
    power = np.array([json.loads(row["state_json"])["power_kw"] for row in sel])
    starts = [
        sum(1 for k in range(1, len(sel)) if power[k, i] > 0 and power[k - 1, i] <= 0)
        for i in range(station.n_pumps)
    ]
    assert day["pump_starts"] == starts
    assert day["pump_run_h"] == pytest.approx(
        [(power[:, i] > 0).sum() * dt_h for i in range(station.n_pumps)]
    )
    assert week["steps"] == len(got)  # the whole log is under 7 days
    overrides = r.overrides(5)
    assert [o["step"] for o in overrides] == [row["step"] for row in got if row["reason"]][::-1][:5]


def test_tail_follows_appends(tmp_path: Path, station: Station) -> None:
    """New rows committed after the reader opened are in the next summary (WAL, read-only)."""
    p = write_synthetic_log(tmp_path / "log.sqlite", station, 50, np.random.default_rng(1), fallback_every=0)
    r = LogReader(p, station)
    assert r.summary()["periods"][1]["steps"] == 50
    con = sqlite3.connect(p)
    row = con.execute("SELECT * FROM transitions WHERE step = 49").fetchone()
    t_next = iso_utc(parse_utc(row[2]) + timedelta(seconds=station.step_s))
    con.execute(
        "INSERT INTO transitions SELECT 50, run_id, ?, level_m, inflow_m3h, total_power_kw, raw_json, state_json, "
        "proposed_json, written_json, wrote, 1, 'policy_error', r_level, r_power, reward, act_ms, cycle_ms "
        "FROM transitions WHERE step = 49",
        (t_next,),
    )
    con.commit()
    con.close()
    assert r.summary()["periods"][1]["steps"] == 51
    assert r.latest()["step"] == 50 and r.latest()["in_charge"] == "fallback (rules)"
    assert r.overrides(1)[0]["reason"] == "policy_error"


def test_read_only_by_construction(log: Path, station: Station) -> None:
    r = LogReader(log, station)
    with pytest.raises(sqlite3.OperationalError, match="readonly|read-only|query_only"):
        r._db.execute("DELETE FROM transitions")


def test_refuses_bad_inputs(tmp_path: Path, log: Path, station: Station) -> None:
    with pytest.raises(DataError, match="no such file"):
        LogReader(tmp_path / "missing.sqlite", station)
    other = tmp_path / "other.sqlite"
    sqlite3.connect(other).execute("CREATE TABLE x(a)").connection.close()
    with pytest.raises(DataError, match="not a wetwell transition log"):
        LogReader(other, station)
    three = station.model_copy(update={"pumps": station.pumps[:3]})
    with pytest.raises(DataError, match="5 pumps at 120.0 s steps, but --station"):
        LogReader(log, three)


def test_empty_log(tmp_path: Path, station: Station) -> None:
    """A service that has just started: tables, no steps yet."""
    from wetwell.service.log import TransitionLog

    TransitionLog(tmp_path / "log.sqlite").close()
    r = LogReader(tmp_path / "log.sqlite", station)
    assert r.latest() is None and r.summary() == {"periods": []} and r.overrides() == []
    assert r.recent(6)["level_m"] == [] and r.step_at("2026-01-01T00:00:00.000Z") is None
