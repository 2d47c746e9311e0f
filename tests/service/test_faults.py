"""Injected faults against a real server on loopback: each falls back to the rules, then recovers.

Each test runs the service open-ended, waits for some clean steps, injects a fault, waits,
repairs it, waits again, and checks the log: the fault window holds fallback rows with the
expected reason and the rule control's frequency set-points; the end of the run is back to
the policy's power set-points with no reason; no step is missing from the log.
"""

from __future__ import annotations

import asyncio
import json
import sqlite3
from collections.abc import Awaitable, Callable
from pathlib import Path

from service_helpers import SPEEDUP, LevelPolicy, TcpProxy, count_rows, make_server, rows, wait_until

from wetwell.config import Station
from wetwell.service.opcua_server import Fault, PlantServer
from wetwell.service.runner import build_service
from wetwell.service.tags import TagMap

Action = Callable[[PlantServer, LevelPolicy, TcpProxy], Awaitable[None]]
CLEAN_STEPS = 8
FAULT_STEPS = 12
RECOVERY_STEPS = 10


def run_phases(
    station: Station,
    tagmap: TagMap,
    pki: Path,
    db: Path,
    phases: list[tuple[Action, Action]],
    timeout_s: float = 1.0,
    watchdog_s: float = 10.0,
) -> tuple[list[tuple[int, int]], list[sqlite3.Row]]:
    """One service run through the proxy, one (inject, repair) fault after another.

    Each phase starts only once the last three steps are clean; returns, per phase, (first
    fault step, first repaired step), and all rows.
    """
    policy = LevelPolicy()

    async def main() -> list[tuple[int, int]]:
        async with make_server(station, pki) as server:
            proxy = TcpProxy(int(server.endpoint.rsplit(":", 1)[1]))
            await proxy.start()
            service = build_service(
                station=station,
                tags=tagmap,
                policy=policy,
                log=db,
                endpoint=f"opc.tcp://127.0.0.1:{proxy.port}",
                speedup=SPEEDUP,
                timeout_s=timeout_s,
                watchdog_s=watchdog_s,
            )
            task = asyncio.create_task(service.run())
            spans = []
            try:
                await wait_until(lambda: count_rows(db) >= CLEAN_STEPS, 30, "clean steps")
                for inject, repair in phases:
                    await wait_until(lambda: all(clean(r) for r in rows(db)[-3:]), 60, "three clean steps")
                    s_in = count_rows(db)
                    await inject(server, policy, proxy)
                    await wait_until(lambda n=s_in + FAULT_STEPS: count_rows(db) >= n, 30, "fault steps")
                    s_out = count_rows(db)
                    await repair(server, policy, proxy)
                    await wait_until(lambda n=s_out + RECOVERY_STEPS: count_rows(db) >= n, 60, "recovery")
                    await wait_until(lambda: all(clean(r) for r in rows(db)[-3:]), 60, "three clean steps")
                    spans.append((s_in, s_out))
            finally:
                service.request_stop()
                await asyncio.wait_for(task, 30)
                await proxy.stop()
            return spans

    spans = asyncio.run(main())
    got = rows(db)
    assert [r["step"] for r in got] == list(range(len(got))), "every step is logged"
    # The station's local rules may have the level above the guard when the service takes over
    # (a race with the plant clock at ×2400): those first rows are the guard's, then it is clean.
    start = next(i for i, r in enumerate(got) if not r["fallback"])
    assert all(r["reason"].startswith(("level_guard", "recovering")) for r in got[:start])
    assert not any(r["fallback"] for r in got[start : spans[0][0]]), "clean before the first fault"
    return spans, got


def run_scenario(
    station: Station,
    tagmap: TagMap,
    pki: Path,
    db: Path,
    inject: Action,
    repair: Action,
    timeout_s: float = 1.0,
    watchdog_s: float = 10.0,
) -> tuple[int, int, list[sqlite3.Row]]:
    """One fault: returns (first fault step, first repaired step, rows)."""
    spans, got = run_phases(station, tagmap, pki, db, [(inject, repair)], timeout_s, watchdog_s)
    return spans[0][0], spans[0][1], got


def clean(row: sqlite3.Row) -> bool:
    """The policy in charge, nothing to report, its set-points written."""
    return row["fallback"] == 0 and row["reason"] == "" and kind(row) == "power_frac"


def kind(row: sqlite3.Row) -> str | None:
    return None if row["written_json"] is None else json.loads(row["written_json"])["kind"]


def check_fallback_and_recovery(
    got: list[sqlite3.Row], s_in: int, s_out: int, reason: str
) -> list[sqlite3.Row]:
    window = got[s_in:s_out]
    hit = [r for r in window if reason in r["reason"]]
    assert hit, f"no row in the fault window gives {reason!r}: {[r['reason'] for r in window]}"
    assert all(r["fallback"] == 1 for r in hit)
    assert all(kind(r) in ("freq_hz", None) for r in hit), "the rule control's frequencies were written"
    tail = got[-3:]
    assert all(clean(r) for r in tail), [(r["fallback"], r["reason"]) for r in tail]
    return hit


SENSOR_FAULTS = [
    ("nan", Fault("nan"), "nan"),
    ("stuck", Fault("stuck"), "stuck"),
    ("out_of_range", Fault(value=99.0), "out_of_range"),
    ("stale", Fault("stale"), "stale"),
    ("bad_status", Fault("bad"), "missing"),
]


def test_level_sensor_faults(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """Level NaN, stuck, out of range, stale and bad status, one after another in one run."""

    def phase(fault: Fault) -> tuple[Action, Action]:
        async def inject(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
            server.inject("Level", fault)

        async def repair(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
            server.inject("Level", None)

        return inject, repair

    spans, got = run_phases(
        station, tagmap, pki, tmp_path / "log.sqlite", [phase(f) for _, f, _ in SENSOR_FAULTS]
    )
    for k, ((name, _, raw_reason), (s_in, s_out)) in enumerate(zip(SENSOR_FAULTS, spans, strict=True)):
        # Rows up to the next phase: the fault window, the recovery, and clean steps after it.
        upto = got[: spans[k + 1][0]] if k + 1 < len(spans) else got
        hit = check_fallback_and_recovery(upto, s_in, s_out, "sensor_invalid:level_m")
        reasons = {json.loads(r["raw_json"])["level_m"].get("invalid", "")[: len(raw_reason)] for r in hit}
        assert reasons == {raw_reason}, (name, reasons)
        # The held (last valid) level is what the state carried, never the corrupted value.
        assert all(3.0 < r["level_m"] < 7.5 for r in hit), name


def test_policy_exception(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    async def inject(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        policy.fail = True

    async def repair(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        policy.fail = False

    s_in, s_out, got = run_scenario(station, tagmap, pki, tmp_path / "log.sqlite", inject, repair)
    hit = check_fallback_and_recovery(got, s_in, s_out, "policy_error:RuntimeError: injected policy failure")
    assert all(r["proposed_json"] is None for r in hit)


def test_server_restart(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    async def inject(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        await server.restart_endpoint(down_s=0.3)

    async def repair(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        return None

    db = tmp_path / "log.sqlite"
    s_in, s_out, got = run_scenario(station, tagmap, pki, db, inject, repair)
    lost = [r for r in got if r["reason"] == "connection_lost"]
    assert lost and all(r["fallback"] == 1 and r["wrote"] == 0 for r in lost)
    check_fallback_and_recovery(got, s_in, len(got), "connection_lost")
    events = [e["kind"] for e in rows(db, "SELECT kind FROM events ORDER BY event_id")]
    assert "connection_lost" in events and "reconnected" in events


def test_connection_dropped(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    async def inject(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        proxy.refuse = True
        proxy.cut()

    async def repair(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        proxy.refuse = False

    db = tmp_path / "log.sqlite"
    s_in, s_out, got = run_scenario(station, tagmap, pki, db, inject, repair)
    check_fallback_and_recovery(got, s_in, s_out, "connection_lost")
    events = [e["kind"] for e in rows(db, "SELECT kind FROM events ORDER BY event_id")]
    assert events.count("reconnect_failed") >= 1 and "reconnected" in events


def test_watchdog_on_a_hung_link(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """Requests that never get an answer (request timeout 5 s) are cut by the 0.3 s watchdog."""

    async def inject(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        proxy.blackhole = True

    async def repair(server: PlantServer, policy: LevelPolicy, proxy: TcpProxy) -> None:
        proxy.blackhole = False
        proxy.cut()

    db = tmp_path / "log.sqlite"
    s_in, s_out, got = run_scenario(station, tagmap, pki, db, inject, repair, timeout_s=5.0, watchdog_s=0.3)
    hit = check_fallback_and_recovery(got, s_in, s_out, "watchdog:0.3s")
    assert all(r["wrote"] == 0 for r in hit)
    events = [e["kind"] for e in rows(db, "SELECT kind FROM events ORDER BY event_id")]
    assert "watchdog" in events and "reconnected" in events
