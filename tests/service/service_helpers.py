"""Shared parts of the service tests: server helpers, and the fault matrix's own policy and proxy.

Nothing here is a mock: ``LevelPolicy`` implements the Controller protocol, and ``TcpProxy``
forwards real bytes between real sockets so a test can cut the network like a cable pull
(both are :mod:`wetwell.service.faultmatrix`'s, so the tests and the matrix run the same parts).
"""

from __future__ import annotations

import asyncio
import socket
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from wetwell.config import Station
from wetwell.control.rules import RuleController
from wetwell.service.faultmatrix import LevelPolicy, TcpProxy
from wetwell.service.opcua_server import PlantServer
from wetwell.service.security import ServerSecurity
from wetwell.station.plant import VirtualStation

__all__ = [
    "LevelPolicy",
    "TcpProxy",
    "SPEEDUP",
    "free_port",
    "make_server",
    "rows",
    "count_rows",
    "wait_until",
]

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
