"""The demo's own agent operating the station through OPC UA (``wetwell control live``, ``make live``).

On the folder ``wetwell demo`` wrote, :func:`run_live`:

1. takes the first ``days`` of the first test episode long enough (the test intake, never
   seen in training) and serves it with the virtual station's physics behind an OPC UA
   server (``PlantServer``, accelerated), from the episode's recorded initial level;
2. runs the control service on it — the probabilistic policy of ``runs/probabilistic``,
   its forecaster of ``forecast/``, the shipped tag map and safety limits — with the
   rolling window filled from ``history.parquet`` (the SCADA record, read through the
   ingest's column map), for every step of those days;
3. reads the transition log back: the share of steps under policy control, the takeover
   reasons, and the figures of :func:`wetwell.evaluate.kpis.figures` (energy, alarm
   records, …) — the same function ``wetwell evaluate`` reports with;
4. beside them, the evaluation's own path for the same steps: the same policy under the
   same :class:`~wetwell.control.safety.SafetySupervisor` in :func:`run_closed_loop` on the
   physics, with the episode forecasts of ``forecasts.parquet`` (as ``wetwell evaluate``
   runs it; and without the supervisor, as ``wetwell evaluate`` runs it today), and the rules
   alone.

It writes ``OUT/live.json`` and ``OUT/live.sqlite`` (the transition log).
"""

from __future__ import annotations

import asyncio
import json
import sqlite3
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.control.base import PumpCommand
from wetwell.errors import DataError
from wetwell.plant import Plant, PlantStep

if TYPE_CHECKING:
    from wetwell.evaluate.kpis import EpisodeResult
    from wetwell.service.loop import ControlService
    from wetwell.service.opcua_server import PlantServer

LIVE_JSON = "live.json"
LIVE_LOG = "live.sqlite"


def _segment(data_dir: Path, station: Station, days: float) -> tuple[int, pd.DataFrame]:
    """The first ``days`` of the first test episode that long (episode id, its rows)."""
    eps = pd.read_parquet(data_dir / "episodes.parquet")
    test = eps[eps["split"] == "test"].sort_values(["episode_id", "step"])
    n = int(round(days * 86400 / station.step_s)) + 1
    for eid, ep in test.groupby("episode_id", sort=True):
        if len(ep) >= n:
            return int(eid), ep.iloc[:n].reset_index(drop=True)
    longest = int(test.groupby("episode_id").size().max()) if len(test) else 0
    raise DataError(
        f"{data_dir}: no test episode spans {days:g} days ({n} steps; the longest has {longest}); "
        "ask for fewer --days"
    )


class RecordingPlant:
    """A plant that keeps every step it made (the served station's true trajectory)."""

    def __init__(self, plant: Plant) -> None:
        self.plant, self.station = plant, plant.station
        self.steps: list[PlantStep] = []

    def reset(self, level_m: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        return self.plant.reset(level_m, online)

    def step(self, command: PumpCommand, inflow_m3h: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        out = self.plant.step(command, inflow_m3h, online)
        self.steps.append(out)
        return out


def _episode_result(level0_m: float, steps: list[PlantStep]) -> EpisodeResult:
    from wetwell.evaluate.kpis import EpisodeResult

    return EpisodeResult(
        level_m=np.array([level0_m] + [s.level_m for s in steps]),
        energy_kwh=np.array([s.energy_kwh for s in steps]),
        outflow_m3h=np.array([s.outflow_m3h for s in steps]),
        power_kw=np.array([s.power_kw for s in steps]),
        overflow_m3=np.array([s.overflow_m3 for s in steps]),
    )


async def start_when_connected(server: PlantServer, service: ControlService) -> None:
    """Open the server's endpoint, connect the service, then start the station's clock.

    So the served station's step 0 is the service's step 0: no steps under the station's
    local rules while the client connects (seconds under load, many steps at a speed-up).
    """
    await server.start_endpoint()
    await service.client.connect(check_nodes=True)
    # PlantServer.start() opens the endpoint and starts the clock together; the clock alone
    # is its _run task (stopped by PlantServer.stop()).
    server._task = asyncio.create_task(server._run())


def _log_rows(db: Path) -> list[sqlite3.Row]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    con.row_factory = sqlite3.Row
    try:
        return list(con.execute("SELECT step, fallback, reason FROM transitions ORDER BY step"))
    finally:
        con.close()


def run_live(
    demo_dir: str | Path,
    out_dir: str | Path,
    station: Station,
    *,
    days: float = 2.0,
    speedup: float = 600.0,
    tags: Path | None = None,
    port: int = 48431,
    policy: Path | None = None,
    progress: Any = None,
) -> dict[str, Any]:
    """Run the demo's probabilistic agent through the OPC UA loop for ``days``; returns live.json.

    ``policy`` replaces ``DEMO/runs/probabilistic`` (another run of the same agent).
    """
    from wetwell.control.ppo.policy import load_policy_controller
    from wetwell.control.rules import RuleController
    from wetwell.control.safety import SafetySupervisor
    from wetwell.evaluate.kpis import EpisodeResult, figures
    from wetwell.evaluate.scenarios import load_test_episodes
    from wetwell.service.opcua_server import PlantServer
    from wetwell.service.runner import build_service
    from wetwell.service.security import ServerSecurity
    from wetwell.service.tags import default_tagmap_path, load_tagmap
    from wetwell.station.plant import VirtualStation
    from wetwell.station.simulate import run_closed_loop

    say = progress or (lambda _m: None)
    root, out = Path(demo_dir), Path(out_dir)
    data_dir = root / "data"
    run_dir = Path(policy) if policy is not None else root / "runs" / "probabilistic"
    for need in (
        data_dir / "episodes.parquet",
        root / "history.parquet",
        run_dir / "policy",
        root / "forecast",
    ):
        if not need.exists():
            raise DataError(f"{need}: not found; run `wetwell demo --out {root}` first")
    out.mkdir(parents=True, exist_ok=True)
    db = out / LIVE_LOG
    for suffix in ("", "-wal", "-shm"):
        Path(f"{db}{suffix}").unlink(missing_ok=True)
    eid, seg = _segment(data_dir, station, days)
    n_steps = len(seg) - 1
    inflow = seg["inflow_m3h"].to_numpy(dtype=float)
    recorded_online = seg[[station.pump_columns(i)[2] for i in range(station.n_pumps)]].to_numpy() >= 0.5
    # The served station has every pump available (its server has no maintenance schedule),
    # so the evaluation's path below runs with the same availability.
    online = np.ones_like(recorded_online)
    start = pd.Timestamp(seg["timestamp"].iloc[0])
    level0 = float(seg["level_m"].iloc[0])
    tagmap = load_tagmap(tags or default_tagmap_path(), station)
    endpoint = f"opc.tcp://127.0.0.1:{port}"
    say(f"test episode {eid}: {n_steps} steps from {start} at {level0:.2f} m; serving at ×{speedup:g}")

    plant = RecordingPlant(VirtualStation(station))
    # Built before the server starts: reading the history export takes a while, and the
    # served station must not run ahead under its local rules meanwhile.
    service = build_service(
        station=station,
        tags=tagmap,
        policy=str(run_dir),
        log=db,
        endpoint=endpoint,
        speedup=speedup,
        steps=n_steps,
        forecaster=root / "forecast",
        history=root / "history.parquet",
        clock_start=start,  # the served days, not the end of the record (which covers them)
    )
    say(service.history_note)

    async def serve_and_run() -> None:
        server = PlantServer(
            station,
            plant,
            endpoint,
            ServerSecurity(out / "pki", {}, True, None),
            speedup=speedup,
            rng=np.random.default_rng(0),
            local_controller=RuleController(),
            start_time=start,
            initial_level_m=level0,
            inflow_m3h=inflow[:-1],
        )
        await start_when_connected(server, service)
        try:
            await service.run()
        finally:
            await server.stop()

    asyncio.run(serve_and_run())
    if len(plant.steps) < n_steps:
        raise DataError(f"the served station made {len(plant.steps)} of {n_steps} steps; run again")
    live = _episode_result(level0, plant.steps[:n_steps])
    rows = _log_rows(db)
    steps = rows
    in_charge = sum(1 for r in steps if not r["fallback"])
    reasons = Counter(
        part.split(":")[0] for r in steps if r["fallback"] for part in r["reason"].split("; ") if part
    )
    examples: dict[str, str] = {}
    for r in steps:
        for part in r["reason"].split("; ") if r["fallback"] else []:
            examples.setdefault(part.split(":")[0], part)

    # The evaluation's path on the same steps: the episode forecasts, the same supervisor.
    eps = {e.episode_id: e for e in load_test_episodes(data_dir, station, ["probabilistic"])}
    ep = eps[eid]
    fc = ep.forecasts["probabilistic"][:n_steps]
    agent = load_policy_controller(run_dir, station)

    def offline(controller: Any, forecasts: bool) -> EpisodeResult:
        traj = run_closed_loop(
            VirtualStation(station),
            controller,
            inflow[:n_steps],
            online[:n_steps],
            level0,
            (lambda k: fc[k]) if forecasts else None,
        )
        power = traj[[station.pump_columns(i)[0] for i in range(station.n_pumps)]].to_numpy()
        return EpisodeResult(
            level_m=np.concatenate([[level0], traj["level_m"].to_numpy()]),
            energy_kwh=traj["energy_kwh"].to_numpy(),
            outflow_m3h=traj["outflow_m3h"].to_numpy(),
            power_kw=power,
            overflow_m3=None,
        )

    supervised = SafetySupervisor(agent, RuleController(), tagmap.safety)
    doc: dict[str, Any] = {
        "demo_dir": str(root),
        "policy": str(run_dir),
        "episode_id": eid,
        "start": str(start),
        "steps": n_steps,
        "days": n_steps * station.step_s / 86400,
        "speedup": speedup,
        "history": service.history_note,
        "recorded_all_pumps_online": bool(recorded_online.all()),
        "policy_in_charge_steps": in_charge,
        "policy_in_charge_share": in_charge / max(n_steps, 1),
        "takeover_reasons": dict(reasons.most_common()),
        "takeover_examples": examples,
        "live": figures(station, [live]),
        "live_log_steps": len(rows),
        "evaluation_path_supervised": figures(station, [offline(supervised, True)]),
        "evaluation_path_unsupervised": figures(station, [offline(agent, True)]),
        "evaluation_path_rules": figures(station, [offline(RuleController(), False)]),
    }
    (out / LIVE_JSON).write_text(json.dumps(doc, indent=2, default=float) + "\n")
    return doc
