"""Latency of one control cycle: read → forecast → act → supervise → write → log.

A real OPC UA server on loopback serves the virtual station; the service runs its real step
(``ControlService._step``: batched read, validation, rolling-window GBT intake forecast,
policy, safety supervisor, batched write, one SQLite transaction) back to back, and the
wall time of each cycle is measured. Two policies: today's rules, and a PPO-sized network
([64, 64] ReLU, Beta means, DIGEST §6) that reads the 60 forecast numbers — so the forecast is
on the critical path. The forecaster is a real GBT quantile model (DIGEST §3) fitted here on
ten days of synthetic intake (small trees, to keep the fit short).

    .venv/bin/python benchmarks/bench_control_cycle.py [--cycles 300] [--out benchmarks/results/control_cycle.md]

Target (issue 8): p50 and p99 under 200 ms on the project machine.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import socket
import sqlite3
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
from common import cpu_model  # noqa: E402

from wetwell.config import Station, default_station_path, load_station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.forecast.forecaster import Forecaster
from wetwell.service.opcua_server import PlantServer
from wetwell.service.runner import build_service
from wetwell.service.security import ServerSecurity
from wetwell.service.tags import default_tagmap_path, load_tagmap
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation


class MlpPolicy:
    """A PPO-sized policy: state (level, online, intake, set-points, 60 forecasts) → [64, 64] → Beta means."""

    needs_forecasts = True

    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng

    def reset(self, station: Station) -> None:
        n = station.n_pumps
        self.n = n
        dim = 1 + n + 1 + n + 3 * 20  # level, online, intake, set-points, q25/q50/q75 × 20 leads
        self.w = [
            self.rng.normal(0, 0.1, (dim, 64)),
            self.rng.normal(0, 0.1, (64, 64)),
            self.rng.normal(0, 0.1, (64, 2 * n)),
        ]
        self.last = np.zeros(n)

    def act(self, obs: Observation) -> PumpCommand:
        assert obs.forecast_m3h is not None
        x = np.concatenate(
            [
                [obs.level_m / 8.0],
                obs.online.astype(float),
                [obs.inflow_m3h / 1e4],
                self.last,
                obs.forecast_m3h.ravel() / 1e4,
            ]
        )
        h = np.maximum(x @ self.w[0], 0.0)
        h = np.maximum(h @ self.w[1], 0.0)
        ab = 1.0 + np.logaddexp(0.0, h @ self.w[2])  # α, β > 1
        mean = ab[: self.n] / (ab[: self.n] + ab[self.n :])
        self.last = mean * obs.online
        return PumpCommand(power_frac=self.last)


def fit_forecaster(station: Station, rng: np.random.Generator) -> tuple[Forecaster, np.ndarray, float]:
    n = int(10 * 86400 / station.step_s)
    frame = generate_intake(
        station.virtual.intake, pd.Timestamp("2014-01-01", tz="UTC"), n, station.step_s, rng
    )
    series = frame["inflow_m3h"]
    t0 = time.perf_counter()
    fc = Forecaster(
        "gbt",
        quantiles=(0.25, 0.5, 0.75),  # the quantiles of the PPO state (DIGEST §6)
        params={"n_estimators": 60, "num_leaves": 15, "learning_rate": 0.1},
        max_rows=3000,
    )
    fc.fit(series, rng=rng)
    return fc, series.to_numpy(), time.perf_counter() - t0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def measure(
    station: Station,
    policy: object,
    forecaster: Forecaster | None,
    history: np.ndarray,
    cycles: int,
    tmp: Path,
) -> np.ndarray:
    tagmap = load_tagmap(default_tagmap_path(), station)
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}"
    server = PlantServer(
        station,
        VirtualStation(station),
        endpoint,
        ServerSecurity(tmp / "pki", allow_anonymous=True),
        speedup=60.0,
        rng=np.random.default_rng(1),
        local_controller=RuleController(),
    )
    async with server:
        service = build_service(
            station=station,
            tags=tagmap,
            policy=policy,  # type: ignore[arg-type]
            log=tmp / f"log-{type(policy).__name__}.sqlite",
            endpoint=endpoint,
            forecaster=forecaster,
        )
        if service.forecast is not None:  # a running service has a full window; start with one
            for x in history[-service.forecast.history_steps :]:
                service.forecast.push(float(x))
        service.supervisor.reset(station)
        service.log.start_run(policy="bench", shadow=False, endpoint=endpoint, config={})
        await service.client.connect()
        times = []
        for _ in range(10):  # warm-up: first requests, first LightGBM calls
            await service._step(service.log.next_step)
        for _ in range(cycles):
            step = service.log.next_step
            t0 = time.perf_counter()
            await service._step(step)
            times.append(time.perf_counter() - t0)
        await service.client.close()
        service.log.close()
        con = sqlite3.connect(service.log.path)
        flagged = con.execute(
            "SELECT COUNT(*), MAX(reason) FROM transitions WHERE fallback = 1 OR reason LIKE '%invalid%' "
            "OR reason LIKE '%unavailable%' OR reason LIKE '%policy_%'"
        ).fetchone()
        con.close()
        if flagged[0]:  # a benchmark of the fallback path would flatter the policy path
            raise RuntimeError(f"{flagged[0]} cycles fell back, e.g. {flagged[1]!r}")
    return np.array(times) * 1e3


def machine() -> str:
    cpu = cpu_model()
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
        ).stdout.strip()
    except OSError:
        commit = "?"
    return (
        f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n"
        f"- machine: {cpu}, {os.cpu_count()} cores, {platform.system()} {platform.release()}\n"
        f"- python {platform.python_version()}, numpy {np.__version__}, commit {commit}\n"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=300)
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "control_cycle.md")
    args = parser.parse_args()
    station = load_station(default_station_path())
    rng = np.random.default_rng(0)
    forecaster, history, fit_s = fit_forecaster(station, rng)
    lines = [
        "# One control cycle: read → forecast → act → supervise → write → log",
        "",
        "`benchmarks/bench_control_cycle.py`: a real asyncua server on 127.0.0.1 serving the virtual",
        "station; the service's real step, back to back (`--cycles` each, after 10 warm-up cycles).",
        f"The GBT intake forecaster ({forecaster.horizon} leads × {len(forecaster.quantiles)} quantiles, "
        f"fitted here in {fit_s:.0f} s) runs in every cycle of the forecast policy.",
        "",
        machine(),
        "| policy | forecast in cycle | cycles | p50 [ms] | p90 [ms] | p99 [ms] | max [ms] | target p50/p99 < 200 ms |",
        "|---|---|---|---|---|---|---|---|",
    ]
    with tempfile.TemporaryDirectory() as d:
        for name, policy, fc in (
            ("rules", RuleController(), None),
            ("PPO-sized MLP + forecasts", MlpPolicy(np.random.default_rng(2)), forecaster),
        ):
            ms = asyncio.run(measure(station, policy, fc, history, args.cycles, Path(d)))
            p50, p90, p99 = np.percentile(ms, [50, 90, 99])
            ok = "yes" if p50 < 200 and p99 < 200 else "NO"
            lines.append(
                f"| {name} | {'GBT, 60 models' if fc else 'none'} | {len(ms)} | {p50:.1f} | {p90:.1f} | {p99:.1f} | {ms.max():.1f} | {ok} |"
            )
            print(lines[-1], flush=True)
    h = history[-forecaster.history_steps :]
    issue = pd.Timestamp("2014-01-11", tz="UTC")
    fc_ms = []
    for _ in range(200):
        t0 = time.perf_counter()
        forecaster.predict_one(h, issue)
        fc_ms.append((time.perf_counter() - t0) * 1e3)
    f50, f99 = np.percentile(fc_ms, [50, 99])
    lines += [
        "",
        f"The forecast alone (`predict_one`, {forecaster.history_steps} steps of history): p50 {f50:.2f} ms, "
        f"p99 {f99:.2f} ms.",
        "The log write is one SQLite transaction with `synchronous=FULL` (an fsync per step), so the",
        "figure includes making each step durable.",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
