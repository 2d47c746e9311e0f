"""The service over a real OPC UA loopback on ``default_motors``: across a night window, the
supervisor runs the clean-out for a policy that does not, and the log names it."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pandas as pd
from service_helpers import SPEEDUP, LevelPolicy, make_server, rows

from wetwell.alarm import cleaned
from wetwell.config import load_station
from wetwell.service.runner import build_service
from wetwell.service.tags import TagMap, default_tagmap_path, load_tagmap


def test_the_service_logs_the_supervisors_clean_out(pki: Path, tmp_path: Path) -> None:
    station = load_station(Path(__file__).parents[2] / "stations" / "default_motors.yaml")
    c = station.cleanout
    assert c is not None and c.window_h == (2.0, 6.0) and station.tariff is not None
    tm: TagMap = load_tagmap(default_tagmap_path(), station)
    tm = tm.model_copy(update={"stale_after_s": 8 * station.step_s})
    db = tmp_path / "log.sqlite"
    # a Sunday 21:50 in Lisbon (UTC in January): the rules' schedule asks for 4 h of history
    # (every_h − 24 h + the window's length) before the window at 02:00 may start a clean-out
    start = pd.Timestamp("2024-01-14 21:50", tz="UTC")

    async def main() -> None:
        async with make_server(station, pki) as server:
            service = build_service(
                station=station,
                tags=tm,
                policy=LevelPolicy(),
                log=db,
                endpoint=server.endpoint,
                steps=210,
                speedup=SPEEDUP,
                clock_start=start,
            )
            await service.run()

    asyncio.run(main())
    got = rows(db)
    assert len(got) == 210
    named = [r for r in got if "cleanout:" in (r["reason"] or "")]
    assert named, "the log names the clean-out"
    times = pd.DatetimeIndex([json.loads(r["state_json"])["station_time"] for r in named])
    local = times.tz_convert(station.tariff.timezone)
    assert (local.hour >= 2).all() and (local.hour < 6).all(), "begun in the window"
    assert all(r["fallback"] == 1 for r in named)
    levels = np.array([r["level_m"] for r in got])
    assert levels[: got.index(named[0])].min() > c.level_m + 1.0  # the policy alone holds it high
    assert cleaned(levels, c).any(), "the level reached the clean-out level"
    after = got.index(named[-1]) + 1
    kinds = [json.loads(r["written_json"])["kind"] for r in got[after:]]
    assert kinds.count("power_frac") > 0.5 * len(kinds), "the policy is back in charge after it"
