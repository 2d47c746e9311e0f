"""Every rule of the quality check and the split follows the station's step (15 min, 1 h).

The tunnel station's virtual record (6 days at its 15-min step; every 4th record of it as an
hourly historian's) read with a station file that gives no threshold at all: the gap
tolerance, the stuck duration, the spike score and the shortest episode come from the step.
On the clean record nothing is flagged; each fault put in is found, and nothing more.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from wetwell.config import Station, default_station_path, load_station, station_from_dict
from wetwell.data.episodes import MIN_EPISODE_S, min_steps_for
from wetwell.data.ingest import ingest
from wetwell.data.resample import VIEW_STEP_S
from wetwell.station.simulate import simulate_history

TUNNEL = default_station_path().parent / "tunnel.yaml"
STEPS = [900.0, 3600.0]


@pytest.fixture(scope="module")
def record_15min() -> pd.DataFrame:
    return simulate_history(load_station(TUNNEL), 6.0, seed=0).history


def _station(step_s: float) -> Station:
    """The tunnel station at ``step_s``, reading canonical columns, with no scada threshold given."""
    data = yaml.safe_load(TUNNEL.read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["control"] = {"step_s": step_s}
    data["scada"] = {}
    return station_from_dict(data, f"tunnel at {step_s:g} s")


def _record(record_15min: pd.DataFrame, step_s: float) -> pd.DataFrame:
    every = int(step_s // 900)
    return record_15min.iloc[::every].reset_index(drop=True)


def _run(rec: pd.DataFrame, station: Station, tmp: Path, name: str) -> dict[str, Any]:
    src = tmp / f"{name}.parquet"
    rec.to_parquet(src)
    res = ingest(src, station, tmp / name)
    return {"q": res.quality, "summary": res.summary}


def test_min_steps_is_the_papers_duration_at_any_step() -> None:
    assert min_steps_for(120.0) == 200  # DIGEST §5
    assert min_steps_for(900.0) == 27  # 6 h 45 min ≥ 6 h 40 min
    assert min_steps_for(3600.0) == 24  # the floor: a day of hourly steps
    assert min_steps_for(60.0) == 400
    assert all(min_steps_for(s) * s >= MIN_EPISODE_S for s in (60.0, 120.0, 300.0, 900.0))


@pytest.mark.parametrize("step_s", STEPS)
def test_thresholds_follow_the_step(tmp_path, record_15min, step_s):
    station = _station(step_s)
    # Derived from the step, none given in the station file.
    assert station.scada.gap_tolerance_s == 2.5 * step_s  # one missing record bridged, two not
    assert station.control.physics_substeps == step_s / 60
    rec = _record(record_15min, step_s)
    n = len(rec)
    clean = _run(rec, station, tmp_path, "clean")
    q, summary = clean["q"], clean["summary"]
    assert q["grid"]["step_s"] == step_s and q["view"]["step_s"] == max(VIEW_STEP_S, step_s)
    assert summary["min_steps"] == min_steps_for(step_s)
    assert q["gaps"]["count"] == 0 and summary["n_episodes"] == 1
    for name in ("level_m", "inflow_m3h", "outflow_m3h"):
        s = q["signals"][name]
        assert (s["stuck"], s["spikes"], s["out_of_range"]) == (0, 0, 0), name  # nothing false

    faulty = rec.copy()
    # A level probe frozen for 6 h, an intake reading that drops out for one record.
    frozen = np.arange(n // 4, n // 4 + int(6 * 3600 / step_s))
    faulty.loc[frozen, "level_m"] = faulty.loc[frozen[0], "level_m"]
    drop = (3 * n) // 4
    faulty.loc[drop, "inflow_m3h"] *= 0.3
    # One missing record is bridged (an interval of 2 steps, ± the historian's jitter); three
    # missing make a gap. The masked frozen stretch is longer than the tolerance too: three
    # episodes, each at least the step's own minimum length (200 steps would leave none at 1 h).
    one, three = n // 2 + 3, np.arange(n // 2 - 3, n // 2)
    faulty = faulty.drop(index=[one, *three]).reset_index(drop=True)
    got = _run(faulty, station, tmp_path, "faulty")
    q, summary = got["q"], got["summary"]
    level = q["signals"]["level_m"]
    assert frozen.size <= level["stuck"] <= frozen.size + 2
    assert q["signals"]["inflow_m3h"]["spikes"] == 1
    assert q["signals"]["inflow_m3h"]["stuck"] == 0 and level["spikes"] == 0
    assert q["gaps"]["count"] == 1 and q["gaps"]["longest_s"] == pytest.approx(4 * step_s, abs=60.0)
    assert summary["n_episodes"] == 3 and summary["n_test"] == 1
    assert summary["steps_min"] >= min_steps_for(step_s) and q["grid"]["short_stretches"] == 0
