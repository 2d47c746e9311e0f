"""Who may open the dashboard, and over what.

* On the loopback address (``127.0.0.1``, ``::1``, ``localhost``) anyone on this machine may
  look: the default, for a control-room PC.
* On any other address — including other loopback aliases such as ``127.0.0.2``, so the
  login can be exercised on one machine — a login is required, checked against the same
  users file and PBKDF2-SHA256 hashes as the OPC UA server (:mod:`wetwell.service.security`),
  and the page is served over HTTPS (``--tls-cert``/``--tls-key``). Without a certificate
  the dashboard refuses to start unless ``--insecure`` is given.

Sessions are random tokens held in this process's memory (a restart logs everyone out),
sent in an ``HttpOnly``, ``SameSite=Strict`` cookie (``Secure`` over HTTPS).
"""

from __future__ import annotations

import ipaddress
import secrets
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from wetwell.errors import ConfigError
from wetwell.service.security import check_password, load_users

LOCAL_HOSTS = ("127.0.0.1", "::1", "localhost")
SESSION_COOKIE = "wetwell_session"
SESSION_S = 12 * 3600.0  # one shift and a half


def parse_listen(listen: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) → (host, port)."""
    host, sep, port = listen.rpartition(":")
    if not sep or not port.isdigit() or not host:
        raise ConfigError(f"--listen {listen!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    host = host.strip("[]")
    if host != "localhost":
        try:
            ipaddress.ip_address(host)
        except ValueError:
            raise ConfigError(f"--listen {listen!r}: {host!r} is not an IP address or 'localhost'") from None
    p = int(port)
    if not 0 <= p <= 65535:
        raise ConfigError(f"--listen {listen!r}: port {p} outside 0-65535")
    return host, p


def is_local(host: str) -> bool:
    return host in LOCAL_HOSTS


@dataclass(frozen=True)
class AccessPolicy:
    """What :func:`access_policy` decided for one ``--listen`` address."""

    login: bool
    tls: bool
    users: dict[str, str] = field(default_factory=dict)


def access_policy(
    host: str,
    users_file: Path | None,
    tls_cert: Path | None,
    tls_key: Path | None,
    insecure: bool,
) -> AccessPolicy:
    """Login and TLS for ``host``, or a :class:`ConfigError` saying what is missing."""
    if (tls_cert is None) != (tls_key is None):
        raise ConfigError("--tls-cert and --tls-key go together; give both (PEM files) or neither")
    for p in (tls_cert, tls_key):
        if p is not None and not p.is_file():
            raise ConfigError(f"{p}: no such file (a PEM certificate / private key)")
    tls = tls_cert is not None
    if is_local(host):
        users = load_users(users_file) if users_file is not None else {}
        return AccessPolicy(login=bool(users), tls=tls, users=users)
    if users_file is None:
        raise ConfigError(
            f"--listen {host}: off the loopback address the dashboard needs a login; give --users FILE "
            f"(the OPC UA server's users file, lines from `wetwell plant hash-password NAME`)"
        )
    users = load_users(users_file)
    if not users:
        raise ConfigError(f"{users_file}: no users; add one with `wetwell plant hash-password NAME`")
    if not tls and not insecure:
        raise ConfigError(
            f"--listen {host}: refusing to send passwords and plant data unencrypted off the loopback "
            f"address; give --tls-cert CERT.pem --tls-key KEY.pem, or --insecure on a network you trust"
        )
    return AccessPolicy(login=True, tls=tls, users=users)


class Sessions:
    """Logged-in browsers: token → (user, expiry [monotonic s])."""

    def __init__(self, users: dict[str, str], lifetime_s: float = SESSION_S) -> None:
        self._users = users
        self._lifetime_s = lifetime_s
        self._tokens: dict[str, tuple[str, float]] = {}
        self._lock = threading.Lock()

    def login(self, user: str, password: str) -> str | None:
        """A new session token for a known user with the right password, else None."""
        stored = self._users.get(user)
        if stored is None or not check_password(password, stored):
            return None
        token = secrets.token_urlsafe(32)
        with self._lock:
            self._tokens[token] = (user, time.monotonic() + self._lifetime_s)
        return token

    def user(self, token: str | None) -> str | None:
        if not token:
            return None
        with self._lock:
            hit = self._tokens.get(token)
            if hit is None:
                return None
            if hit[1] < time.monotonic():
                del self._tokens[token]
                return None
            return hit[0]

    def logout(self, token: str | None) -> None:
        with self._lock:
            self._tokens.pop(token or "", None)
