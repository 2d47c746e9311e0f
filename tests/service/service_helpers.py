"""Shared parts of the service tests: real controllers, a real TCP proxy, server helpers.

Nothing here is a mock: the controllers implement the Controller protocol, the proxy
forwards real bytes between real sockets so a test can cut the network like a cable pull.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.service.opcua_server import PlantServer
from wetwell.service.security import ServerSecurity
from wetwell.station.plant import VirtualStation

SPEEDUP = 2400.0  # 120 s steps → 50 ms of wall time per step


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_server(
    station: Station,
    pki: Path,
    *,
    port: int | None = None,
    users: dict[str, str] | None = None,
    allow_anonymous: bool = True,
    speedup: float = SPEEDUP,
    seed: int = 0,
    trusted_clients: Path | None = None,
) -> PlantServer:
    endpoint = f"opc.tcp://127.0.0.1:{port or free_port()}"
    return PlantServer(
        station,
        VirtualStation(station),
        endpoint,
        ServerSecurity(pki, users or {}, allow_anonymous, trusted_clients),
        speedup=speedup,
        rng=np.random.default_rng(seed),
        local_controller=RuleController(),
    )


class LevelPolicy:
    """A small proportional policy on power set-points (a stand-in for PPO, same protocol).

    Runs two variable-speed pumps (three above 6.6 m) at a power share that grows with the
    level; ``fail`` makes it raise, ``delay_s`` makes it slow.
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
            raise RuntimeError("policy blew up (injected)")
        if self.delay_s:
            time.sleep(self.delay_s)
        n = self.station.n_pumps
        vfd = np.flatnonzero(self.station.is_vfd & obs.online)
        n_run = 3 if obs.level_m > 6.6 else 2
        frac = np.zeros(n)
        share = float(np.clip(0.55 + 0.6 * (obs.level_m - 6.0), 0.3, 1.0))
        frac[vfd[:n_run]] = share
        return PumpCommand(power_frac=frac)


class TcpProxy:
    """Forwards 127.0.0.1:listen_port → 127.0.0.1:target_port; :meth:`cut` drops every link."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self.port = free_port()
        self.refuse = False
        self.blackhole = False  # swallow bytes silently: a link that hangs without closing
        self._writers: list[asyncio.StreamWriter] = []
        self._server: asyncio.base_events.Server | None = None

    async def start(self) -> None:
        self._server = await asyncio.start_server(self._handle, "127.0.0.1", self.port)

    async def stop(self) -> None:
        self.cut()
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()

    def cut(self) -> None:
        for w in self._writers:
            with contextlib.suppress(Exception):
                w.transport.abort()
        self._writers.clear()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        if self.refuse:
            writer.transport.abort()
            return
        try:
            up_r, up_w = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.transport.abort()
            return
        self._writers += [writer, up_w]

        async def pipe(src: asyncio.StreamReader, dst: asyncio.StreamWriter) -> None:
            with contextlib.suppress(Exception):
                while data := await src.read(65536):
                    if self.blackhole:
                        continue
                    dst.write(data)
                    await dst.drain()
            with contextlib.suppress(Exception):
                dst.transport.abort()

        await asyncio.gather(pipe(reader, up_w), pipe(up_r, writer))


def rows(db: Path, sql: str = "SELECT * FROM transitions ORDER BY step") -> list[sqlite3.Row]:
    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    con.row_factory = sqlite3.Row
    try:
        return list(con.execute(sql))
    finally:
        con.close()


def count_rows(db: Path) -> int:
    if not db.exists():
        return 0
    try:
        return int(rows(db, "SELECT COUNT(*) AS n FROM transitions")[0]["n"])
    except sqlite3.OperationalError:
        return 0


async def wait_until(pred: Callable[[], Any], timeout_s: float, what: str) -> None:
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.02)
