"""A forecasting-only user: an export of timestamps and inflow alone, through ``ingest`` and
``forecast fit`` with the station file as it is (issue 14, "Partial exports").

The tunnel station's virtual history is exported the way its utility sends it (a units row,
inflow as m³ per 15 min, local time with DST), then cut to the timestamp and inflow columns.
Ingest must accept it and say the other signals are missing; the forecaster must fit on it
and forecast its episodes; the emulator stage must refuse, naming what it still needs.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.config import default_station_path, load_station
from wetwell.station.export import export_frame
from wetwell.station.simulate import simulate_history

TUNNEL = default_station_path().parent / "tunnel.yaml"


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, [str(a) for a in args])
    assert "Traceback" not in result.output, result.output
    return result.exit_code, " ".join(result.output.split())


def test_ingest_and_forecast_fit_on_timestamps_and_inflow_alone(tmp_path: Path) -> None:
    st = load_station(TUNNEL)
    # The user's station file maps what the export has: the timestamp and the inflow.
    raw = yaml.safe_load(TUNNEL.read_text())
    raw["scada"]["columns"] = {"inflow_m3h": raw["scada"]["columns"]["inflow_m3h"]}
    station_file = tmp_path / "inflow_only.yaml"
    station_file.write_text(yaml.safe_dump(raw, sort_keys=False, allow_unicode=True))
    history = simulate_history(st, 21.0, seed=5, start="2024-03-20").history
    frame, units = export_frame(history, st)
    keep = [st.scada.timestamp.column, st.scada.columns["inflow_m3h"].column]
    unit_of = dict(zip(frame.columns, units, strict=True))
    src = tmp_path / "inflow.csv"
    with src.open("w", newline="") as fh:
        fh.write(",".join(keep) + "\n" + ",".join(unit_of[c] for c in keep) + "\n")
        out = frame[keep].copy()
        out[keep[0]] = pd.DatetimeIndex(out[keep[0]]).strftime(st.scada.timestamp.format or "%Y-%m-%d %H:%M")
        out.to_csv(fh, index=False, header=False)

    # Three weeks with one long stretch without an outage: the chronological split puts nearly
    # all of it in test, says so and names the fix; --max-steps cuts the stretch.
    code, text = _run("ingest", src, "--station", station_file, "--out", tmp_path / "long")
    assert code == 0, text
    long = json.loads((tmp_path / "long" / "quality.json").read_text())
    assert long["episodes"]["test_steps_frac"] > 0.5
    assert any("--max-steps" in w for w in long["split_warnings"])
    code, text = _run(
        "ingest", src, "--station", station_file, "--out", tmp_path / "short", "--max-steps", "30"
    )
    assert code == 2 and "--max-steps 30" in text and "at least 54" in text
    assert not (tmp_path / "short").exists()
    code, text = _run(
        "ingest", src, "--station", station_file, "--out", tmp_path / "data", "--max-steps", "200"
    )
    assert code == 0, text
    quality = json.loads((tmp_path / "data" / "quality.json").read_text())
    assert quality["validity_signals"] == ["inflow_m3h"]
    eps = quality["episodes"]
    assert eps["max_steps"] == 200 and eps["steps_max"] <= 200 and eps["steps_min"] >= eps["min_steps"]
    assert abs(eps["test_steps_frac"] - 0.2) < 0.1 and not quality["split_warnings"]
    assert "partial export" in quality["notes"]["level_m"]
    grid = pd.read_parquet(tmp_path / "data" / "grid.parquet")
    # m³ per 15 min read back as m³/h by the record's own interval: the grid holds the
    # simulated intake's volume (records held to the next one, against grid means × step)
    t = pd.DatetimeIndex(history["timestamp"])
    held_s = np.diff(t.as_unit("ns").asi8) / 1e9
    record_m3 = float((history["inflow_m3h"].to_numpy()[:-1] * held_s).sum() / 3600.0)
    valid = grid["inflow_m3h"].notna()
    assert valid.mean() > 0.9
    grid_m3 = float(grid.loc[valid, "inflow_m3h"].sum() * st.step_s / 3600.0)
    assert grid_m3 == pytest.approx(record_m3 * valid.mean(), rel=0.02)

    code, text = _run(
        "forecast",
        "fit",
        "--data",
        tmp_path / "data",
        "--station",
        station_file,
        "--out",
        tmp_path / "fc",
        "--horizon",
        "4",
        "--trials",
        "0",
        "--folds",
        "2",
        "--episode-folds",
        "2",
    )
    assert code == 0, text
    doc = json.loads((tmp_path / "fc" / "suite.json").read_text())
    assert doc["horizon"] == 4 and doc["step_s"] == 900 and doc["timezone"] == "Europe/Lisbon"
    assert (tmp_path / "fc" / "auto" / "forecaster.json").is_file()
    # the episode forecasts the agents train and are tested on: every episode step, finite
    fc = pd.read_parquet(tmp_path / "data" / "forecasts.parquet")
    episodes = pd.read_parquet(tmp_path / "data" / "episodes.parquet")
    assert len(fc) == len(episodes)
    assert np.isfinite(fc.filter(like="fc_q").to_numpy()).mean() > 0.95

    code, text = _run(
        "emulator", "fit", "--station", station_file, "--data", tmp_path / "data", "--out", tmp_path / "em"
    )
    assert code != 0
    assert "level_m" in text and "outflow_m3h" in text
    assert not (tmp_path / "em").exists()
