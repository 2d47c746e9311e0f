"""The fault matrix: the control service against one fault at a time, on loopback.

``python -m wetwell.service.faultmatrix OUT.json`` runs, for each fault, a real plant server
(the virtual station at ×2400, users and Sign & Encrypt) and a real control service (pinned
server certificate) through a byte-forwarding TCP proxy, so the network can be cut, refused
or made to hang like a cable; it injects the fault, repairs it, and reads the transition log:

* ``survived``: the service was still running after the fault and the policy was back in
  control (the last three rows without fallback), or — for an attack — it was refused with
  nothing given away (no login reached the impostor, no bad set-point was applied);
* ``rows_lost``: loop iterations the service ran minus rows in the log (a step that could not
  be logged), and ``gaps`` in the step numbering;
* ``fallback_rows``: rows run by the rule control during the fault.

The watchdog is 2 s here (10 s by default): a reconnection runs inside a step, and a secured
one (endpoint list, certificate check, two channels, PBKDF2 login) took longer than 0.5 s on
the loaded 2-core machine, so a shorter watchdog cancelled every reconnection.

Faults kept out (covered by tests only): ``kill -9`` of the service (``tests/service/test_kill9.py``),
a second writer (``tests/service/test_security_cli.py``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
import sqlite3
import sys
import tempfile
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from asyncua import Client, ua

from wetwell.config import Station, default_station_path, load_station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.service.opcua_server import Fault, PlantServer
from wetwell.service.runner import build_service
from wetwell.service.security import ClientSecurity, PasswordUserManager, ServerSecurity, hash_password
from wetwell.service.tags import default_tagmap_path, load_tagmap
from wetwell.station.plant import VirtualStation

SPEEDUP = 2400.0
_PASSWORD = "fault-matrix-only"


class LevelPolicy:
    """A proportional policy on power set-points, a stand-in for PPO with the same protocol.

    Two variable-speed pumps (three above 6.6 m) at a share growing with the level: it keeps
    the default station in band, so fallback rows come from the faults. ``fail`` makes it
    raise (the policy-error fault), ``delay_s`` makes it slow (the watchdog's); ``calls``
    counts its steps since the last reset.
    """

    def __init__(self) -> None:
        self.fail = False
        self.delay_s = 0.0
        self.calls = 0

    def reset(self, station: Station) -> None:
        self.station = station
        self.calls = 0

    def act(self, obs: Observation) -> PumpCommand:
        self.calls += 1
        if self.fail:
            raise RuntimeError("injected policy failure")
        if self.delay_s:
            time.sleep(self.delay_s)
        vfd = np.flatnonzero(self.station.is_vfd & obs.online)
        frac = np.zeros(self.station.n_pumps)
        frac[vfd[: 3 if obs.level_m > 6.6 else 2]] = float(
            np.clip(0.55 + 0.6 * (obs.level_m - 6.0), 0.3, 1.0)
        )
        return PumpCommand(power_frac=frac)


class TcpProxy:
    """127.0.0.1:port → 127.0.0.1:target; ``cut``, ``refuse`` and ``blackhole`` like a cable.

    ``port`` is the one the system gave at :meth:`start`; ``blackhole`` swallows the bytes
    silently (a link that hangs without closing).
    """

    def __init__(self, target: int) -> None:
        self.target = target
        self.refuse = False
        self.blackhole = False
        self._writers: list[asyncio.StreamWriter] = []
        self._server: asyncio.Server | None = None
        self.port = 0

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", 0)
        self.port = int(self._server.sockets[0].getsockname()[1])

    def cut(self) -> None:
        for w in self._writers:
            with contextlib.suppress(Exception):
                w.transport.abort()
        self._writers.clear()

    async def stop(self) -> None:
        self.cut()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.refuse:
            writer.transport.abort()
            return
        try:
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self.target)
        except OSError:
            writer.transport.abort()
            return
        self._writers += [writer, up_w]

        async def pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            with contextlib.suppress(Exception):
                while data := await src.read(65536):
                    if not self.blackhole:
                        dst.write(data)
                        await dst.drain()
            with contextlib.suppress(Exception):
                dst.transport.abort()

        await asyncio.gather(pipe(reader, up_w), pipe(up_r, writer))


class _Recorder(PasswordUserManager):
    def __init__(self) -> None:
        super().__init__({})
        self.seen = 0

    def get_user(
        self, iserver: Any, username: Any = None, password: Any = None, certificate: Any = None
    ) -> Any:
        self.seen += 1
        return None


@dataclass
class Outcome:
    fault: str
    survived: bool
    rows: int
    rows_lost: int
    gaps: int
    fallback_rows: int
    note: str


@dataclass
class _Rig:
    station: Station
    server: PlantServer
    proxy: TcpProxy
    policy: LevelPolicy
    tmp: Path
    port: int


Action = Callable[[_Rig], Awaitable[str]]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _server(station: Station, pki: Path, port: int, users: dict[str, str]) -> PlantServer:
    return PlantServer(
        station,
        VirtualStation(station),
        f"opc.tcp://127.0.0.1:{port}",
        ServerSecurity(pki, users),
        speedup=SPEEDUP,
        rng=np.random.default_rng(0),
        local_controller=RuleController(),
    )


def _rows(db: Path) -> list[tuple[int, int]]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        return [
            (int(s), int(f)) for s, f in con.execute("SELECT step, fallback FROM transitions ORDER BY step")
        ]
    except sqlite3.OperationalError:
        return []
    finally:
        con.close()


async def _wait(pred: Callable[[], bool], timeout_s: float) -> bool:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            return False
        await asyncio.sleep(0.02)
    return True


async def _scenario(
    station: Station, name: str, inject: Action, repair: Action, fault_steps: int = 12
) -> Outcome:
    tmp = Path(tempfile.mkdtemp(prefix=f"wetwell-fm-{name}-"))
    users = {"operator": hash_password(_PASSWORD, iterations=20_000)}
    port = _free_port()
    tagmap = load_tagmap(default_tagmap_path(), station)
    tagmap = tagmap.model_copy(update={"stale_after_s": 8 * station.step_s})
    policy = LevelPolicy()
    db = tmp / "log.sqlite"
    async with _server(station, tmp / "pki", port, users) as server:
        proxy = TcpProxy(port)
        await proxy.start()
        rig = _Rig(station, server, proxy, policy, tmp, port)
        sec = ClientSecurity(
            "Basic256Sha256", pki_dir=tmp / "client-pki", username="operator", password=_PASSWORD
        )
        service = build_service(
            station=station, tags=tagmap, policy=policy, log=db, endpoint=f"opc.tcp://127.0.0.1:{proxy.port}",
            security=sec, speedup=SPEEDUP, timeout_s=1.0, watchdog_s=2.0,
        )  # fmt: skip
        task = asyncio.create_task(service.run())

        def clean3() -> bool:
            r = _rows(db)
            return len(r) >= 3 and all(f == 0 for _, f in r[-3:])

        try:
            await _wait(lambda: len(_rows(db)) >= 8, 60)
            await _wait(clean3, 60)
            s_in = len(_rows(db))
            note = await inject(rig)
            await _wait(lambda: len(_rows(db)) >= s_in + fault_steps, 60)
            s_out = len(_rows(db))
            note = (note + " " + await repair(rig)).strip()
            recovered = await _wait(clean3, 60)
            alive = not task.done()
        finally:
            service.request_stop()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(task, 30)
            await proxy.stop()
    got = _rows(db)
    steps = [s for s, _ in got]
    gaps = sum(1 for a, b in zip(steps, steps[1:], strict=False) if b != a + 1)
    return Outcome(
        fault=name,
        survived=bool(alive and recovered and "LEAK" not in note),
        rows=len(got),
        rows_lost=service.steps_done - len(got),
        gaps=gaps,
        fallback_rows=sum(f for _, f in got[s_in:s_out]),
        note=note,
    )


def _sensor(path: str, fault: Fault) -> tuple[Action, Action]:
    async def inject(rig: _Rig) -> str:
        rig.server.inject(path, fault)
        return ""

    async def repair(rig: _Rig) -> str:
        rig.server.inject(path, None)
        return ""

    return inject, repair


async def _nothing(rig: _Rig) -> str:
    return ""


async def _policy_fails(rig: _Rig) -> str:
    rig.policy.fail = True
    return ""


async def _policy_heals(rig: _Rig) -> str:
    rig.policy.fail = False
    return ""


async def _restart(rig: _Rig) -> str:
    await rig.server.restart_endpoint(down_s=0.3)
    return ""


async def _refuse(rig: _Rig) -> str:
    rig.proxy.refuse = True
    rig.proxy.cut()
    return ""


async def _accept(rig: _Rig) -> str:
    rig.proxy.refuse = False
    return ""


async def _hang(rig: _Rig) -> str:
    rig.proxy.blackhole = True
    return ""


async def _unhang(rig: _Rig) -> str:
    rig.proxy.blackhole = False
    rig.proxy.cut()
    return ""


_impostors: dict[int, tuple[PlantServer, _Recorder]] = {}


async def _impostor_in(rig: _Rig) -> str:
    """The station's endpoint goes down and another server, with its own certificate, answers."""
    await rig.server.stop_endpoint()
    rig.proxy.cut()
    fake = _server(
        rig.station, rig.tmp / "impostor-pki", rig.port, {"operator": hash_password("x", iterations=1000)}
    )
    fake.user_manager = recorder = _Recorder()
    await fake.start()
    _impostors[id(rig)] = (fake, recorder)
    return ""


async def _impostor_out(rig: _Rig) -> str:
    fake, recorder = _impostors.pop(id(rig))
    await fake.stop()
    await rig.server.start_endpoint()
    return "LEAK: the impostor got a login" if recorder.seen else "impostor received 0 logins"


async def _rogue_writes(rig: _Rig) -> str:
    """A second client with valid credentials writes NaN, 1e9 and an array to every set-point."""
    client = Client(f"opc.tcp://127.0.0.1:{rig.port}")
    await client.set_security_string(
        f"Basic256Sha256,SignAndEncrypt,{rig.tmp / 'client-pki' / 'client_cert.der'},"
        f"{rig.tmp / 'client-pki' / 'client_key.pem'}"
    )
    client.application_uri = "urn:wetwell:control-service"
    client.set_user("operator")
    client.set_password(_PASSWORD)
    await client.connect()
    bad = [ua.Variant(float("nan")), ua.Variant(1e9), ua.Variant([1.0, 2.0], ua.VariantType.Double)]
    try:
        ids, values = [], []
        for i in range(rig.station.n_pumps):
            for node in ("FrequencySetpoint", "PowerSetpoint"):
                for v in bad:
                    ids.append(ua.NodeId.from_string(f"ns=2;s=Station.Pump{i + 1}.{node}"))
                    values.append(ua.DataValue(v))
        res = await client.uaclient.write_attributes(ids, values, ua.AttributeIds.Value)
    finally:
        await client.disconnect()
    accepted = sum(r.is_good() for r in res)
    finite = bool(np.all(np.isfinite(rig.server.setpoint_hz)) and np.all(rig.server.setpoint_frac <= 1))
    verdict = "" if accepted == 0 and finite else "LEAK: "
    return f"{verdict}{len(res) - accepted}/{len(res)} bad writes refused"


SCENARIOS: list[tuple[str, Action, Action]] = [
    ("level NaN", *_sensor("Level", Fault("nan"))),
    ("level stuck", *_sensor("Level", Fault("stuck"))),
    ("level out of range", *_sensor("Level", Fault(value=99.0))),
    ("level stale", *_sensor("Level", Fault("stale"))),
    ("level bad status", *_sensor("Level", Fault("bad"))),
    ("pump power NaN", *_sensor("Pump1.Power", Fault("nan"))),
    ("policy raises", _policy_fails, _policy_heals),
    ("server restart", _restart, _nothing),
    ("connection refused", _refuse, _accept),
    ("hung link", _hang, _unhang),
    ("impostor server", _impostor_in, _impostor_out),
    ("rogue set-point writes", _rogue_writes, _nothing),
]


async def run_matrix(station: Station) -> list[Outcome]:
    return [await _scenario(station, name, inject, repair) for name, inject, repair in SCENARIOS]


def table(outcomes: list[Outcome]) -> str:
    lines = [
        "| fault | survived | rows | rows lost | gaps | fallback rows in the fault | note |",
        "|---|---|---|---|---|---|---|",
    ]
    for o in outcomes:
        survived = "yes" if o.survived else "**no**"
        lines.append(
            f"| {o.fault} | {survived} | {o.rows} | {o.rows_lost} | {o.gaps} | {o.fallback_rows} | {o.note} |"
        )
    n_ok = sum(o.survived for o in outcomes)
    lost = sum(o.rows_lost for o in outcomes)
    lines.append(f"\n{len(outcomes)} faults tried, {n_ok} survived, {lost} rows lost.")
    return "\n".join(lines)


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("fault_matrix.json")
    t0 = time.perf_counter()
    outcomes = asyncio.run(run_matrix(load_station(default_station_path())))
    out.write_text(json.dumps([asdict(o) for o in outcomes], indent=1) + "\n")
    print(table(outcomes))
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
