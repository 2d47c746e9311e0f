"""The dashboard in a real headless browser against a live station server and control service.

The virtual station's OPC UA server and the control service run on loopback in a
background thread (the same `PlantServer` and `build_service` that `wetwell plant serve`
and `wetwell control run` build); the dashboard runs as its own `wetwell dashboard`
process; chromium loads the page. Checked against the log itself: the level and step
shown, the forecast fan (the numbers drawn are the numbers logged), a forced fallback
(a NaN level reading) shown within two control steps, and the final level after the
service stops. A screenshot is saved (see ``artifact_dir``).
"""

from __future__ import annotations

import asyncio
import json
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from dashboard_helpers import Dashboard, artifact_dir, chrome, free_port, wait_for
from service_helpers import LevelPolicy, make_server, rows

from wetwell.config import Station
from wetwell.service.opcua_server import Fault, PlantServer
from wetwell.service.runner import build_service
from wetwell.service.tags import TagMap

SPEEDUP = 120.0  # 120 s steps → 1 s of wall time per step: a loaded 2-core machine keeps up
POLL_S = 0.1


class RecentQuantiles:
    """A small probabilistic intake forecaster (the service's Forecaster protocol).

    Lead k: the last reading plus the empirical quantiles of the k-step changes seen in the
    window — a persistence forecast with its own spread, which widens with the lead.
    """

    history_steps = 12
    horizon = 8
    quantiles = (0.05, 0.25, 0.5, 0.75, 0.95)

    def predict_one(self, history_m3h: np.ndarray, issue_time: pd.Timestamp) -> np.ndarray:
        out = np.empty((len(self.quantiles), self.horizon))
        for k in range(1, self.horizon + 1):
            d = history_m3h[k:] - history_m3h[:-k]
            out[:, k - 1] = history_m3h[-1] + np.quantile(d, self.quantiles) * np.sqrt(k)
        return np.maximum(out, 0.0)


class LiveStation:
    """Server + service in a thread with its own event loop, until :meth:`stop`."""

    def __init__(self, station: Station, tagmap: TagMap, pki: Path, db: Path) -> None:
        self.db = db
        self.loop: asyncio.AbstractEventLoop | None = None
        self.server: PlantServer | None = None
        self._stop: asyncio.Event | None = None
        self.error: BaseException | None = None
        self._ready = threading.Event()

        async def main() -> None:
            self.loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            async with make_server(station, pki, speedup=SPEEDUP) as server:
                self.server = server
                service = build_service(
                    station=station,
                    tags=tagmap,
                    policy=LevelPolicy(),
                    log=db,
                    endpoint=server.endpoint,
                    speedup=SPEEDUP,
                    forecaster=RecentQuantiles(),
                )
                task = asyncio.create_task(service.run())
                self._ready.set()
                await self._stop.wait()
                service.request_stop()
                await asyncio.wait_for(task, 30)

        def run() -> None:
            try:
                asyncio.run(main())
            except BaseException as err:  # surfaced by stop()
                self.error = err
            finally:
                self._ready.set()

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        assert self._ready.wait(60), "server and service did not start"
        if self.error:
            raise self.error

    def inject(self, tag: str, fault: Fault | None) -> None:
        assert self.loop is not None and self.server is not None
        self.loop.call_soon_threadsafe(self.server.inject, tag, fault)

    def stop(self) -> None:
        if self.loop is not None and self._stop is not None and self.thread.is_alive():
            self.loop.call_soon_threadsafe(self._stop.set)
        self.thread.join(60)
        if self.error:
            raise self.error


def last_row(db: Path) -> Any:
    got = rows(db, "SELECT * FROM transitions ORDER BY step DESC LIMIT 1")
    return got[0] if got else None


def shown(driver: Any) -> dict[str, Any]:
    """What the page shows now, read in one script call (the page cannot change in between)."""
    return driver.execute_script(
        """
        const gd = document.getElementById('chart-intake');
        const fan = (gd && gd.data ? gd.data : []).filter(t => t.meta === 'fan').map(t => t.y);
        return {step: document.body.dataset.step,
                level: document.getElementById('level-now').dataset.value,
                level_text: document.getElementById('level-now').textContent,
                fallback: document.getElementById('in-charge').dataset.fallback,
                in_charge: document.getElementById('in-charge').textContent,
                reason: document.getElementById('reason-now').textContent,
                overrides: document.getElementById('overrides').textContent,
                fan: fan};
        """
    )


def test_live_dashboard(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    db = tmp_path / "log.sqlite"
    live = LiveStation(station, tagmap, pki, db)
    dash = None
    driver = None
    try:
        fc = RecentQuantiles()
        # Forecasts exist once the rolling window is full.
        wait_for(
            lambda: db.exists() and len(rows(db)) >= fc.history_steps + 4, 60, "steps with forecasts", 0.1
        )
        port = free_port()
        dash = Dashboard(
            ["--log", str(db), "--listen", f"127.0.0.1:{port}", "--poll-s", str(POLL_S), "--window-h", "1"],
            f"http://127.0.0.1:{port}/",
            tmp_path,
        )
        driver = chrome()
        driver.get(dash.url)
        wait_for(lambda: shown(driver)["level"], 60, "the page's first data", 0.05)

        # The page keeps up: it shows a step at most two behind the log's last one ...
        def current() -> dict[str, Any] | None:
            x = shown(driver)
            return x if x["fan"] and int(x["step"]) >= last_row(db)["step"] - 2 else None

        s = wait_for(current, 30, "the page within two steps of the log")
        # ... and the level shown is the level logged at that step.
        row = rows(db, f"SELECT * FROM transitions WHERE step = {int(s['step'])}")[0]
        assert float(s["level"]) == row["level_m"]
        assert s["level_text"] == f"{row['level_m']:.2f}"

        # The fan drawn is the forecast logged at that step: every quantile row, every lead.
        logged = np.array(json.loads(row["state_json"])["forecast_m3h"])
        assert logged.shape == (len(fc.quantiles), fc.horizon)
        drawn = np.array(s["fan"], dtype=float)
        order = [0, 4, 1, 3, 2]  # traces go outside-in: (q05, q95), (q25, q75), then the median
        np.testing.assert_allclose(drawn, logged[order], rtol=0, atol=1e-9)
        assert (logged[-1] - logged[0])[-1] > 0, "a real fan: the outer band has width"
        assert s["fallback"] == "0" and "LevelPolicy" in s["in_charge"]

        # A forced fallback: the level reading turns NaN. The page must show the fallback
        # before the log is more than two steps past the first fallback row.
        before = last_row(db)["step"]
        live.inject("Level", Fault("nan"))
        seen = wait_for(
            lambda: (x := shown(driver))["fallback"] == "1" and x, 30, "fallback on the page", 0.01
        )
        at = last_row(db)["step"]
        fb = rows(
            db, f"SELECT step, reason FROM transitions WHERE step > {before} AND fallback = 1 ORDER BY step"
        )
        assert fb, "the log has the fallback rows"
        assert at - fb[0]["step"] <= 2, f"shown {at - fb[0]['step']} steps after the first fallback row"
        assert "sensor_invalid:level_m" in seen["reason"] and "fallback (rules)" in seen["in_charge"]
        assert "sensor_invalid:level_m" in seen["overrides"]

        # A few fallback steps on the chart and the history drawn, then the picture.
        wait_for(lambda: last_row(db)["step"] >= at + 3, 30, "three more steps", 0.1)
        wait_for(
            lambda: driver.execute_script("return document.getElementById('hist-note').textContent"),
            20,
            "history",
        )
        time.sleep(3 * POLL_S)
        driver.save_screenshot(str(artifact_dir(tmp_path) / "dashboard.png"))
        live.inject("Level", None)

        # Service stopped: the page settles on the last logged step and shows its level.
        live.stop()
        final = last_row(db)
        got = wait_for(
            lambda: (x := shown(driver))["step"] == str(final["step"]) and x, 10, "the last step on the page"
        )
        assert float(got["level"]) == final["level_m"]
    finally:
        live.stop()
        if driver is not None:
            driver.quit()
        if dash is not None:
            dash.stop()
