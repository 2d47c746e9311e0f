"""The SQLite transition log: WAL, one transaction per step, resume, the sars view."""

from __future__ import annotations

import json
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from wetwell.config import Station
from wetwell.service.log import StepRecord, TransitionLog, reward_terms


def record(step: int, level_m: float = 6.0, reward: float = 1.0) -> StepRecord:
    return StepRecord(
        step=step,
        time_s=1.7e9 + step,
        level_m=level_m,
        inflow_m3h=6000.0,
        total_power_kw=100.0,
        raw={"level_m": {"value": level_m}},
        state={"level_m": level_m, "forecast_m3h": np.full((3, 2), np.nan)},
        proposed={"kind": "power_frac", "values": [0.5, 0.5]},
        written={"kind": "power_frac", "values": [0.5, 0.5]},
        fallback=False,
        reason="",
        r_level=3.0,
        r_power=-0.2,
        reward=reward,
        act_ms=0.1,
        cycle_ms=2.0,
    )


def test_wal_schema_resume_and_view(tmp_path: Path) -> None:
    path = tmp_path / "log.sqlite"
    log = TransitionLog(path)
    log.start_run(policy="rules", shadow=False, endpoint="opc.tcp://x", config={"a": 1})
    for k in range(3):
        log.append(record(k, reward=float(k)))
    with pytest.raises(ValueError, match="out of order"):
        log.append(record(7))
    log.close()

    con = sqlite3.connect(path)
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    state = json.loads(con.execute("SELECT state_json FROM transitions WHERE step=0").fetchone()[0])
    assert state["forecast_m3h"] == [[None, None], [None, None], [None, None]]  # NaN → null, valid JSON
    # sars pairs the action of step t with the reward observed at step t + 1.
    sars = con.execute("SELECT step, reward FROM sars ORDER BY step").fetchall()
    assert sars == [(0, 1.0), (1, 2.0)]
    con.close()

    again = TransitionLog(path)
    assert again.next_step == 3
    again.start_run(policy="rules", shadow=True, endpoint="opc.tcp://x", config={})
    again.append(record(3))
    again.close()
    con = sqlite3.connect(path)
    assert con.execute("SELECT first_step FROM runs ORDER BY run_id").fetchall() == [(0,), (3,)]
    con.close()


def test_reward_terms_follow_the_paper(station: Station) -> None:
    p = np.array([110.0, 55.0, 0.0, 0.0, 0.0])
    # DIGEST §6: +3 in band, −600 outside, −ΣP/P_installed; r = 1·r_level + 0.4·r_power.
    r_level, r_power, r = reward_terms(6.0, p, station)
    assert (r_level, r_power) == (3.0, pytest.approx(-165.0 / 550.0))
    assert r == pytest.approx(3.0 - 0.4 * 165.0 / 550.0)
    assert reward_terms(7.3, p, station)[0] == -600.0
    assert reward_terms(2.9, p, station)[0] == -600.0
    assert np.isnan(reward_terms(float("nan"), p, station)[2])


def test_committed_steps_survive_kill_9(tmp_path: Path) -> None:
    """A writer killed with SIGKILL mid-stream loses nothing it committed."""
    path = tmp_path / "log.sqlite"
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        from test_transition_log import record
        from wetwell.service.log import TransitionLog
        log = TransitionLog({str(path)!r})
        log.start_run(policy="rules", shadow=False, endpoint="x", config={{}})
        k = 0
        while True:
            log.append(record(k))
            print(k, flush=True)
            k += 1
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    last = -1
    for line in proc.stdout:
        last = int(line)
        if last >= 200:
            break
    proc.kill()
    proc.wait()
    con = sqlite3.connect(path)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    steps = [r[0] for r in con.execute("SELECT step FROM transitions ORDER BY step")]
    con.close()
    assert steps == list(range(len(steps))) and len(steps) >= last + 1
