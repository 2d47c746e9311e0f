"""`kill -9` of the service mid-run, then a restart: nothing committed is lost, the log resumes."""

from __future__ import annotations

import asyncio
import os
import signal
import sqlite3
import sys
from pathlib import Path

from service_helpers import SPEEDUP, count_rows, make_server, rows, wait_until

from wetwell.config import Station
from wetwell.service.tags import default_tagmap_path

CLI = [sys.executable, "-c", "from wetwell.cli import main; main()"]


def control_args(endpoint: str, db: Path, *extra: str) -> list[str]:
    return [
        *CLI,
        "control",
        "run",
        "--endpoint",
        endpoint,
        "--tags",
        str(default_tagmap_path()),
        "--policy",
        "rules",
        "--log",
        str(db),
        "--speedup",
        str(SPEEDUP),
        "--quiet",
        *extra,
    ]


def test_kill_9_then_resume(station: Station, pki: Path, tmp_path: Path) -> None:
    db = tmp_path / "log.sqlite"

    async def main() -> tuple[int, int, int]:
        async with make_server(station, pki) as server:
            proc = await asyncio.create_subprocess_exec(
                *control_args(server.endpoint, db),
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.PIPE,
            )
            try:
                await wait_until(lambda: count_rows(db) >= 40, 60, "40 committed steps")
                seen = count_rows(db)
                os.kill(proc.pid, signal.SIGKILL)
            finally:
                if proc.returncode is None:
                    proc.kill()
                await proc.wait()
            killed_rc = proc.returncode
            after_kill = count_rows(db)
            again = await asyncio.create_subprocess_exec(
                *control_args(server.endpoint, db, "--steps", "10"),
                stdout=asyncio.subprocess.DEVNULL,
                stderr=asyncio.subprocess.PIPE,
            )
            try:
                _, err = await asyncio.wait_for(again.communicate(), 60)
            finally:
                if again.returncode is None:
                    again.kill()
                    await again.wait()
            assert again.returncode == 0, err.decode()[-2000:]
            assert killed_rc == -signal.SIGKILL
            return seen, after_kill, count_rows(db)

    seen, after_kill, final = asyncio.run(main())
    assert after_kill >= seen, "every step committed before the kill is still there"
    con = sqlite3.connect(db)
    assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    con.close()
    got = rows(db)
    assert [r["step"] for r in got] == list(range(final)), "no gap, no duplicate"
    assert final == after_kill + 10, "the restarted service resumed after the last committed step"
    runs = rows(db, "SELECT run_id, first_step FROM runs ORDER BY run_id")
    assert [(r["run_id"], r["first_step"]) for r in runs] == [(1, 0), (2, after_kill)]
    assert all(r["wrote"] for r in got[after_kill:]), "the resumed service drives the pumps"
