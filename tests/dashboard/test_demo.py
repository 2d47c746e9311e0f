"""`wetwell dashboard --demo`: the README's one command — server, service and dashboard — as processes."""

from __future__ import annotations

import json
import signal
import socket
import sqlite3
import subprocess
import time
import urllib.request
from pathlib import Path

import pytest
from dashboard_helpers import free_port, wait_for

from wetwell.dashboard.commands import WETWELL


@pytest.mark.slow
def test_demo_runs_live_and_stops_its_children(tmp_path: Path) -> None:
    port, opcua = free_port(), free_port()
    proc = subprocess.Popen(
        [*WETWELL, "dashboard", "--demo", "--listen", f"127.0.0.1:{port}", "--opcua-port", str(opcua),
         "--speedup", "240"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
    )  # fmt: skip
    log = tmp_path / "demo-live" / "log.sqlite"

    def now() -> dict | None:  # type: ignore[type-arg]
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/now", timeout=5) as resp:
                got = json.loads(resp.read())["now"]
            return got if got is not None and got["step"] >= 3 else None
        except OSError:
            assert proc.poll() is None, proc.stdout.read().decode() if proc.stdout else ""
            return None

    try:
        got = wait_for(now, 120, "the demo's dashboard with three steps", 0.5)
        assert got["policy"] == "rules" and got["connected"] and got["level_m"] is not None
        con = sqlite3.connect(f"file:{log}?mode=ro", uri=True)
        level = con.execute("SELECT level_m FROM transitions WHERE step = ?", (got["step"],)).fetchone()[0]
        con.close()
        assert got["level_m"] == level
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(60)
    # Its children are gone: the service logged its clean stop, the OPC UA port is free again.
    con = sqlite3.connect(f"file:{log}?mode=ro", uri=True)
    kinds = [k for (k,) in con.execute("SELECT kind FROM events ORDER BY event_id")]
    con.close()
    assert kinds[-1] == "stop", kinds
    time.sleep(0.5)
    with pytest.raises(ConnectionRefusedError):  # nobody listens there any more
        socket.create_connection(("127.0.0.1", opcua), timeout=2).close()
