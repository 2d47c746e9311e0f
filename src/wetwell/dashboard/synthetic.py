"""A transition log of any length in the service's own schema, for tests and the benchmark.

The rows have the shape :class:`wetwell.service.loop.ControlService` writes (state, raw
reads per tag, proposed and written commands, forecasts, reasons), with a seeded random
walk for the level; they are inserted in one transaction because a year of one-commit
steps at ``synchronous=FULL`` would take hours of fsyncs.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np

from wetwell.config import Station
from wetwell.service.log import SCHEMA, SCHEMA_VERSION, reward_terms, utc_iso


def write_synthetic_log(
    path: str | Path,
    station: Station,
    n_steps: int,
    rng: np.random.Generator,
    *,
    start_s: float = 1_767_225_600.0,  # 2026-01-01T00:00Z
    horizon: int = 20,
    n_quantiles: int = 3,
    fallback_every: int = 500,
) -> Path:
    """Write ``n_steps`` transitions of ``station`` at ``station.step_s`` from ``start_s`` [Unix s]."""
    p = Path(path)
    n = station.n_pumps
    dt = station.step_s
    lv = station.levels
    rated = np.array([pump.rated_power_kw for pump in station.pumps])
    level = np.empty(n_steps)
    x = lv.setpoint_m
    steps = rng.normal(0.0, 0.03, n_steps)
    for i in range(n_steps):
        x = float(np.clip(x + steps[i] - 0.01 * (x - lv.setpoint_m), lv.bottom_m, lv.overflow_m))
        level[i] = x
    inflow = (
        300.0 + 150.0 * np.sin(np.arange(n_steps) * dt / 86400.0 * 2 * np.pi) + rng.normal(0, 20, n_steps)
    )
    db = sqlite3.connect(str(p), isolation_level=None)
    db.execute("PRAGMA journal_mode=WAL")
    db.executescript(SCHEMA)
    db.execute("INSERT OR IGNORE INTO meta(key, value) VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
    db.execute("BEGIN")
    config = {"station": station.name, "n_pumps": n, "step_s": dt, "speedup": 1.0, "forecaster": "synthetic"}
    db.execute(
        "INSERT INTO runs(run_id, started_utc, first_step, policy, shadow, endpoint, config_json) "
        "VALUES (1, ?, 0, 'rules', 0, 'opc.tcp://127.0.0.1:4840', ?)",
        (utc_iso(start_s), json.dumps(config)),
    )
    db.execute(
        "INSERT INTO events(time_utc, run_id, step, kind, detail) VALUES (?, 1, NULL, 'start', 'run 1')",
        (utc_iso(start_s),),
    )
    rows = []
    for i in range(n_steps):
        t_s = start_s + i * dt
        n_run = 1 + int(level[i] > lv.setpoint_m) + int(level[i] > lv.alarm_m)
        power = np.zeros(n)
        power[:n_run] = 0.6 * rated[:n_run]
        freq = np.where(power > 0, 42.0, 0.0)
        fc = inflow[i] + np.outer(np.linspace(-1, 1, n_quantiles), 10.0 * np.arange(1, horizon + 1))
        fallback = fallback_every > 0 and i % fallback_every == 0
        raw = {
            "level_m": {"value": level[i], "source_time_s": t_s, "good": True},
            "inflow_m3h": {"value": inflow[i], "source_time_s": t_s, "good": True},
            "outflow_m3h": {"value": inflow[i], "source_time_s": t_s, "good": True},
        }
        for k in range(n):
            p_kw, f_hz, on = station.pump_columns(k)
            raw[p_kw] = {"value": power[k], "source_time_s": t_s, "good": True}
            raw[f_hz] = {"value": freq[k], "source_time_s": t_s, "good": True}
            raw[on] = {"value": 1.0, "source_time_s": t_s, "good": True}
        state = {
            "level_m": level[i],
            "inflow_m3h": inflow[i],
            "online": [1] * n,
            "power_kw": power.tolist(),
            "freq_hz": freq.tolist(),
            "forecast_m3h": fc.round(3).tolist(),
        }
        cmd = json.dumps({"kind": "freq_hz", "values": freq.tolist()})
        r_level, r_power, rew = reward_terms(float(level[i]), power, station)
        rows.append(
            (
                i,
                utc_iso(t_s),
                float(level[i]),
                float(inflow[i]),
                float(power.sum()),
                json.dumps(raw),
                json.dumps(state),
                cmd,
                cmd,
                int(fallback),
                "sensor_invalid:level_m" if fallback else "",
                r_level,
                r_power,
                rew,
            )
        )
    db.executemany(
        "INSERT INTO transitions(step, run_id, time_utc, level_m, inflow_m3h, total_power_kw, raw_json, "
        "state_json, proposed_json, written_json, wrote, fallback, reason, r_level, r_power, reward, "
        "act_ms, cycle_ms) VALUES (?, 1, ?, ?, ?, ?, ?, ?, ?, ?, 1, ?, ?, ?, ?, ?, 0.1, 2.0)",
        rows,
    )
    db.execute("COMMIT")
    db.close()
    return p
