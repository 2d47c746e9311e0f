"""`wetwell control run` as a process: one writer per log and per station, a bounded start,
no secret in the log or the output, and stop events that say what was written."""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path

from service_helpers import SPEEDUP, count_rows, free_port, make_server, rows, wait_until

from wetwell.config import Station
from wetwell.service.lock import log_lock_path
from wetwell.service.runner import build_service
from wetwell.service.security import hash_password
from wetwell.service.tags import TagMap, default_tagmap_path

CLI = [sys.executable, "-c", "from wetwell.cli import main; main()"]
PASSWORD = "pl4nt-s3cret-7781"


def control_args(endpoint: str, db: Path, *extra: str) -> list[str]:
    return [
        *CLI, "control", "run", "--endpoint", endpoint, "--tags", str(default_tagmap_path()),
        "--policy", "rules", "--log", str(db), "--speedup", str(SPEEDUP), "--quiet", *extra,
    ]  # fmt: skip


def test_second_control_run_on_one_log_is_refused_before_connecting(
    station: Station, pki: Path, tmp_path: Path
) -> None:
    db = tmp_path / "log.sqlite"

    async def main() -> tuple[int, int, str, int]:
        async with make_server(station, pki) as server:
            first = await asyncio.create_subprocess_exec(
                *control_args(server.endpoint, db), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
            )
            try:
                await wait_until(lambda: count_rows(db) >= 5, 60, "the first service's steps")
                # The second points at a listener that counts connections: it must never get one.
                hits: list[int] = []
                listener = await asyncio.start_server(lambda r, w: hits.append(1), "127.0.0.1", free_port())
                port = listener.sockets[0].getsockname()[1]
                second = await asyncio.create_subprocess_exec(
                    *control_args(f"opc.tcp://127.0.0.1:{port}", db, "--steps", "3"),
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                )
                out, err = await asyncio.wait_for(second.communicate(), 60)
                listener.close()
                rc = second.returncode
                assert rc is not None
            finally:
                first.terminate()
                await asyncio.wait_for(first.wait(), 30)
            return first.pid, rc, (out + err).decode(), len(hits)

    pid, rc, text, connections = asyncio.run(main())
    assert rc == 2 and connections == 0
    assert f"transition log {db} is in use by PID {pid}" in text and str(log_lock_path(db)) in text
    assert "Traceback" not in text
    runs = rows(db, "SELECT run_id FROM runs")
    assert len(runs) == 1, "the second service never started a run"
    got = rows(db)
    assert [r["step"] for r in got] == list(range(len(got)))


def test_one_writer_per_station(station: Station, tagmap: TagMap, tmp_path: Path) -> None:
    """Two logs, one station: the second writer is refused (naming this PID); a shadow one may watch."""
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}"

    def build(name: str, shadow: bool = False) -> object:
        return build_service(
            station=station,
            tags=tagmap,
            policy="rules",
            log=tmp_path / name,
            endpoint=endpoint,
            shadow=shadow,
        )

    first = build("a.sqlite")
    try:
        build("b.sqlite")
        raise AssertionError("a second writer to the same station was accepted")
    except Exception as err:  # noqa: BLE001 - the message is the point
        assert f"the station at {endpoint} is in use by PID {os.getpid()}" in str(err), err
        assert "--shadow" in str(err)
    watcher = build("c.sqlite", shadow=True)
    for s in (first, watcher):
        s.log.close()  # type: ignore[attr-defined]
    build("b.sqlite").log.close()  # type: ignore[attr-defined]


def test_start_without_a_server_ends_within_the_timeout(tmp_path: Path) -> None:
    db = tmp_path / "log.sqlite"
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}"  # nothing listens there
    t0 = time.monotonic()
    proc = subprocess.run(
        control_args(endpoint, db, "--connect-timeout-s", "2", "--steps", "5"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    wall_s = time.monotonic() - t0
    assert proc.returncode == 3, proc.stderr[-2000:]
    assert "--connect-timeout-s" in proc.stderr and "Traceback" not in proc.stderr
    events = rows(db, "SELECT kind, detail FROM events ORDER BY event_id")
    failed = [e["detail"] for e in events if e["kind"] == "connect_failed"]
    assert len(failed) >= 3 and all(d.startswith(f"attempt {k + 1}:") for k, d in enumerate(failed))
    assert failed[-1].endswith("giving up")
    stop = [e["detail"] for e in events if e["kind"] == "stop"]
    assert stop == [
        "0 steps logged, set-points written in 0 of them; no set-point decided, nothing written on stop"
    ]
    # The process starts Python and imports (a few s on a loaded machine), then waits 2 s at most.
    assert wall_s < 2.0 + 20.0
    assert rows(db) == []


def test_no_secret_in_the_log_or_the_output(station: Station, tmp_path: Path) -> None:
    """A full secured run: the password is in no byte of the log, its WAL, the pin, or the output."""
    db = tmp_path / "log.sqlite"
    env = {**os.environ, "WETWELL_OPCUA_PASSWORD": PASSWORD}
    users = {"operator": hash_password(PASSWORD)}

    async def main() -> tuple[int, bytes]:
        server = make_server(station, tmp_path / "server-pki", users=users, allow_anonymous=False)
        async with server:
            args = control_args(
                server.endpoint, db, "--steps", "8", "--security", "Basic256Sha256,SignAndEncrypt",
                "--user", "operator", "--pki", str(tmp_path / "client-pki"),
            )  # fmt: skip
            proc = await asyncio.create_subprocess_exec(
                *args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
            )
            out, err = await asyncio.wait_for(proc.communicate(), 120)
            assert proc.returncode is not None
            return proc.returncode, out + err

    rc, output = asyncio.run(main())
    assert rc == 0, output.decode()[-2000:]
    secret = PASSWORD.encode()
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert db in files and any(p.name.endswith(".server-pin.json") for p in files)
    leaks = [str(p) for p in files if secret in p.read_bytes()]
    assert leaks == [] and secret not in output
    events = rows(db, "SELECT kind, detail FROM events ORDER BY event_id")
    stop = [e["detail"] for e in events if e["kind"] == "stop"][0]
    assert stop.startswith(
        "8 steps logged, set-points written in 8 of them; rule control's last safe set-points"
    )
    # And a URL that carries the password is refused before anything is written.
    url = f"opc.tcp://operator:{PASSWORD}@127.0.0.1:{free_port()}"
    refused = subprocess.run(control_args(url, tmp_path / "other.sqlite"), capture_output=True, timeout=60)
    assert refused.returncode == 2 and b"carries a user name or password" in refused.stderr
    assert secret not in refused.stdout + refused.stderr
    assert not (tmp_path / "other.sqlite").exists()
