"""``stages.prepare_station``: the chain simulate → ingest → (forecast) → emulator, resumable by its markers."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from wetwell.config import default_station_path, station_from_dict
from wetwell.stages import prepare_station


def test_a_rerun_skips_the_done_stages_and_redoes_the_rest(tmp_path: Path) -> None:
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["scada"]["gap_tolerance_s"] = 1200
    st = station_from_dict(data, "stages test")
    opts = {"checks": False, "drift": False}
    first = prepare_station(
        tmp_path, st, days=10, seed=4, emulator_options=opts, ingest_options={"min_steps": 100}
    )
    assert set(first) == {"simulate", "ingest", "emulator"}  # no forecast options: no forecast stage
    assert not any(info.get("skipped") for info in first.values())
    for stage in first:
        marker = json.loads((tmp_path / f"{stage}.done").read_text())
        assert marker["seconds"] >= 0
    assert (tmp_path / "emulator" / "emulator.json").is_file() and first["simulate"]["days"] == 10

    ingested = (tmp_path / "data" / "episodes.parquet").stat().st_mtime_ns
    (tmp_path / "emulator.done").unlink()  # as if the emulator fit had been interrupted
    second = prepare_station(
        tmp_path, st, days=10, seed=4, emulator_options=opts, ingest_options={"min_steps": 100}
    )
    assert second["simulate"].get("skipped") and second["ingest"].get("skipped")
    assert not second["emulator"].get("skipped") and (tmp_path / "emulator.done").is_file()
    assert (tmp_path / "data" / "episodes.parquet").stat().st_mtime_ns == ingested

    third = prepare_station(
        tmp_path, st, days=10, seed=4, emulator_options=opts, fresh=True, ingest_options={"min_steps": 100}
    )
    assert not any(info.get("skipped") for info in third.values())
