"""One writer per transition log and per station: exclusive ``flock`` locks that name their holder.

A :class:`WriterLock` is a file opened 0600 and locked with ``fcntl.flock(LOCK_EX | LOCK_NB)``;
the holder writes its PID and what it drives into it. The kernel drops the lock when the
holder's process ends, however it ends (``kill -9`` included), so a stale lock file never
blocks a restart. A second process that finds the lock taken stops before it connects to
anything, with the holder's PID in the message.

``flock`` works between processes of one host; a log on a network file system, or a station
reached under two different host names, is not covered (docs/service.md).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from wetwell.errors import ConfigError

if TYPE_CHECKING:
    from wetwell.service.log import TransitionLog


class WriterLock:
    """An exclusive lock on ``path`` held until :meth:`release` or the end of the process."""

    def __init__(self, path: Path, what: str, fix: str, note: str = "") -> None:
        self.path = path
        self._fd: int | None = None
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 4096, 0).decode(errors="replace").strip()
            os.close(fd)
            pid, _, held_for = holder.partition("\n")
            who = f"PID {pid}" if pid else "another process (PID not yet written)"
            raise ConfigError(
                f"{what} is in use by {who}{f' ({held_for})' if held_for else ''}; lock file {path}. {fix}"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n{note}\n".encode(), 0)
        self._fd = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def __del__(self) -> None:  # a service dropped without close() must not hold the lock
        self.release()

    def release(self) -> None:
        fd, self._fd = self._fd, None
        if fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)
            os.close(fd)  # closing the only descriptor drops the flock


def log_lock_path(log: Path) -> Path:
    """``<log>.lock`` beside the transition log."""
    return log.with_name(log.name + ".lock")


def plant_lock_path(endpoint: str) -> Path:
    """A per-user lock file for the station at ``endpoint`` (host and port, case-folded)."""
    parts = urlsplit(endpoint)
    key = f"{(parts.hostname or '').lower()}:{parts.port or 4840}"
    base = Path(os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()) / f"wetwell-{os.getuid()}"
    base.mkdir(mode=0o700, exist_ok=True)
    if base.stat().st_uid != os.getuid():
        raise ConfigError(
            f"{base}: the lock folder belongs to another user; remove it or set $XDG_RUNTIME_DIR"
        )
    return base / f"plant-{hashlib.sha256(key.encode()).hexdigest()[:16]}.lock"


def lock_plant(endpoint: str, log: Path) -> WriterLock:
    """The lock of the one service that may write set-points to the station at ``endpoint``."""
    return WriterLock(
        plant_lock_path(endpoint),
        f"the station at {endpoint}",
        "Only one service may write its set-points: stop the other one, or run this one with --shadow",
        note=f"writes to {endpoint}, logs to {log}",
    )


def open_writer_log(log: Path, endpoint: str, shadow: bool) -> TransitionLog:
    """The transition log, locked; unless ``shadow``, also the station's writer lock."""
    from wetwell.service.log import TransitionLog  # log.py imports this module

    tlog = TransitionLog(log)
    if not shadow:
        try:
            tlog.hold(lock_plant(endpoint, log))
        except BaseException:
            tlog.close()
            raise
    return tlog
