"""The holes of issue 20, one test each, against real asyncua servers and clients on loopback.

Trust only the station (a fake server with its own certificate gets no password), keep its
secrets (key modes, passphrase, URLs with credentials), equal work for failed logins with a
per-client back-off, anonymous access only on loopback, and station-side set-point checks.
"""

from __future__ import annotations

import asyncio
import logging
import os
import shutil
import stat
import time
from pathlib import Path
from typing import Any

import pytest
from asyncua import Client, ua
from service_helpers import SPEEDUP, free_port, make_server, rows

from wetwell.config import Station
from wetwell.errors import ConfigError
from wetwell.service.opcua_client import ScadaClient
from wetwell.service.runner import build_service
from wetwell.service.security import (
    CLIENT_URI,
    ClientSecurity,
    LoginBackoff,
    PasswordUserManager,
    ServerSecurity,
    check_anonymous,
    check_endpoint,
    ensure_certificate,
    hash_password,
    read_password,
)
from wetwell.service.tags import TagMap
from wetwell.service.trust import UntrustedServer, pin_path

PASSWORD = "tr0ub4dor&3-station"


class RecordingUsers(PasswordUserManager):
    """What an impostor's server would do: keep every user name and password it is sent."""

    def __init__(self) -> None:
        super().__init__({}, allow_anonymous=False)
        self.seen: list[tuple[str | None, str | None]] = []

    def get_user(
        self, iserver: Any, username: Any = None, password: Any = None, certificate: Any = None
    ) -> Any:
        self.seen.append((username, password))
        return None


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


# ---------------------------------------------------------------------------- hole 1: trust the station only
def test_fake_server_with_its_own_certificate_gets_no_password(
    station: Station, tagmap: TagMap, pki: Path, tmp_path: Path
) -> None:
    """First use pins the station; an impostor on the same endpoint is refused before the login."""
    users = {"operator": hash_password(PASSWORD)}
    port = free_port()
    log = tmp_path / "run.sqlite"
    sec = ClientSecurity(
        "Basic256Sha256", pki_dir=tmp_path / "client-pki", username="operator", password=PASSWORD
    )

    def service() -> Any:
        return build_service(
            station=station, tags=tagmap, policy="rules", log=log, endpoint=f"opc.tcp://127.0.0.1:{port}",
            security=sec, steps=3, speedup=SPEEDUP,
        )  # fmt: skip

    async def main() -> tuple[str, list[Any], list[Any]]:
        async with make_server(station, pki, port=port, users=users, allow_anonymous=False):
            assert await service().run() == 3
        fake = make_server(station, tmp_path / "impostor-pki", port=port, users=users, allow_anonymous=False)
        fake.user_manager = recorder = RecordingUsers()
        async with fake:
            with pytest.raises(UntrustedServer) as refused:
                await service().run()
            # The recorder is live: a client told to trust the impostor does hand it the password.
            trusting = tmp_path / "trusting"
            trusting.mkdir()
            shutil.copy(tmp_path / "impostor-pki" / "server_cert.der", trusting)
            naive = ScadaClient(
                fake.endpoint, tagmap, ClientSecurity(**{**sec.__dict__, "trusted_servers": trusting})
            )
            with pytest.raises(ConfigError, match="BadUserAccessDenied"):
                await naive.connect()
            control = list(recorder.seen)
            recorder.seen.clear()
        return str(refused.value), recorder.seen, control

    message, seen, control = asyncio.run(main())
    assert seen == [], "the impostor received a login"
    assert control == [("operator", PASSWORD)]
    pin = pin_path(log)
    assert "no credentials were sent" in message and str(pin) in message
    assert _mode(pin) == 0o600
    events = rows(log, "SELECT kind, detail FROM events ORDER BY event_id")
    kinds = [e["kind"] for e in events]
    assert (
        kinds.count("server_trusted") == 1 and "first use" in events[kinds.index("server_trusted")]["detail"]
    )
    assert "server_refused" in kinds
    assert not any(PASSWORD in e["detail"] for e in events)


def test_trusted_servers_folder(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """With --trusted-servers only the listed certificate is accepted, and nothing is pinned."""
    users = {"operator": hash_password(PASSWORD)}
    trusted = tmp_path / "trusted"
    trusted.mkdir()
    base = ClientSecurity("Basic256Sha256", pki_dir=tmp_path / "cpki", username="operator", password=PASSWORD)
    sec = ClientSecurity(**{**base.__dict__, "trusted_servers": trusted})

    async def main() -> tuple[str, str]:
        server = make_server(station, pki, users=users, allow_anonymous=False)
        other = make_server(station, tmp_path / "other-pki", users=users, allow_anonymous=False)
        other.user_manager = recorder = RecordingUsers()
        async with server, other:
            shutil.copy(pki / "server_cert.der", trusted / "station.der")
            good = ScadaClient(server.endpoint, tagmap, sec)
            await good.connect()
            await good.close()
            bad = ScadaClient(other.endpoint, tagmap, sec)
            with pytest.raises(UntrustedServer) as err:
                await bad.connect()
        assert recorder.seen == []
        return good.admitted or "", str(err.value)

    admitted, refused = asyncio.run(main())
    assert str(trusted) in admitted
    assert "BadCertificateUntrusted" in refused and "is not in --trusted-servers" in refused


# ---------------------------------------------------------------------------- hole 2: private keys
def test_keys_are_private_and_looser_ones_refused(tmp_path: Path) -> None:
    d = tmp_path / "pki"

    async def make(passphrase: str | None = None, where: Path = d) -> Any:
        return await ensure_certificate(where, "client", CLIENT_URI, server=False, passphrase=passphrase)

    pair = asyncio.run(make())
    assert _mode(d) == 0o700 and _mode(pair.key_pem) == 0o600 and _mode(pair.cert_der) == 0o600
    first = pair.cert_der.read_bytes()
    assert asyncio.run(make()).cert_der.read_bytes() == first, "an existing certificate is reused"

    os.chmod(pair.key_pem, 0o644)
    with pytest.raises(ConfigError, match=rf"mode 0644.*chmod 600 {pair.key_pem}"):
        asyncio.run(make())
    os.chmod(pair.key_pem, 0o600)
    os.chmod(d, 0o755)
    with pytest.raises(ConfigError, match=rf"chmod 700 {d}"):
        asyncio.run(make())

    # A passphrase encrypts the key at rest; without it the key does not load.
    e = tmp_path / "pki-encrypted"
    enc = asyncio.run(make("correct battery", e))
    assert enc.key_pem.read_bytes().startswith(b"-----BEGIN ENCRYPTED PRIVATE KEY-----")
    with pytest.raises(ConfigError, match="WETWELL_PKI_PASSPHRASE"):
        asyncio.run(make(None, e))
    assert asyncio.run(make("correct battery", e)).cert_der == enc.cert_der


def test_encrypted_keys_in_a_real_session(
    station: Station, tagmap: TagMap, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Server and client both run on passphrase-protected keys ($WETWELL_PKI_PASSPHRASE)."""
    monkeypatch.setenv("WETWELL_PKI_PASSPHRASE", "at rest")
    users = {"operator": hash_password(PASSWORD)}
    sec = ClientSecurity(
        "Basic256Sha256", pki_dir=tmp_path / "c", username="operator", password=PASSWORD,
        pin_file=tmp_path / "pin.json",
    )  # fmt: skip

    async def main() -> int:
        async with make_server(station, tmp_path / "s", users=users, allow_anonymous=False) as server:
            client = ScadaClient(server.endpoint, tagmap, sec)
            await client.connect()
            n = len(await client.read())
            await client.close()
            return n

    assert asyncio.run(main()) == len(tagmap.reads)
    for key in (tmp_path / "s" / "server_key.pem", tmp_path / "c" / "client_key.pem"):
        assert key.read_bytes().startswith(b"-----BEGIN ENCRYPTED PRIVATE KEY-----")


# ---------------------------------------------------------------------------- hole 3: credentials
def test_url_with_credentials_refused_without_repeating_them() -> None:
    for url in (f"opc.tcp://operator:{PASSWORD}@127.0.0.1:4840", f"opc.tcp://{PASSWORD}@127.0.0.1:4840"):
        with pytest.raises(ConfigError) as err:
            check_endpoint(url)
        assert PASSWORD not in str(err.value) and "opc.tcp://***@127.0.0.1:4840" in str(err.value)
    assert check_endpoint("opc.tcp://127.0.0.1:4840") == "opc.tcp://127.0.0.1:4840"


def test_password_sources(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("WETWELL_OPCUA_PASSWORD", raising=False)
    with pytest.raises(ConfigError, match="never on the command line"):
        read_password("operator")
    f = tmp_path / "pw"
    f.write_text(PASSWORD + "\n")
    os.chmod(f, 0o640)
    with pytest.raises(ConfigError, match=rf"mode 0640.*chmod 600 {f}"):
        read_password("operator", f)
    os.chmod(f, 0o600)
    assert read_password("operator", f) == PASSWORD
    monkeypatch.setenv("WETWELL_OPCUA_PASSWORD", "from-env")
    assert read_password("operator") == "from-env"
    assert PASSWORD not in repr(ClientSecurity("Basic256Sha256", username="operator", password=PASSWORD))


def test_password_never_over_an_unencrypted_channel(tagmap: TagMap) -> None:
    with pytest.raises(ConfigError, match="never sent over an unencrypted channel"):
        ScadaClient("opc.tcp://127.0.0.1:4840", tagmap, ClientSecurity(username="operator", password="x"))
    with pytest.raises(ConfigError, match="only allowed on loopback"):
        ScadaClient("opc.tcp://192.0.2.10:4840", tagmap, ClientSecurity())


# ---------------------------------------------------------------------------- logins
def test_unknown_user_costs_the_same_work(tmp_path: Path) -> None:
    """A refusal takes as long for an unknown name as for a known name with a wrong password."""
    manager = PasswordUserManager({"operator": hash_password(PASSWORD, iterations=40_000)})
    manager.backoff = LoginBackoff(free_failures=10**9)  # time the check itself, not the lock-out

    def timed(user: str) -> float:
        t0 = time.perf_counter()
        assert manager.get_user(None, username=user, password="wrong", certificate=b"c") is None
        return time.perf_counter() - t0

    # Interleaved, and the minimum of each: the work itself, without the shared machine's noise.
    # Before the fix an unknown name was refused at once (ratio ~0); the issue measured 69 vs 147 ms.
    pairs = [(timed("operator"), timed("nobody")) for _ in range(15)]
    known, unknown = min(p[0] for p in pairs), min(p[1] for p in pairs)
    assert 0.6 < unknown / known < 1.6, (known, unknown)
    assert known > 5e-3, "the PBKDF2 work is really done"
    assert manager.get_user(None, username="operator", password=PASSWORD, certificate=b"c") is not None


def test_login_backoff_per_client() -> None:
    b = LoginBackoff(free_failures=2, initial_s=1.0, max_s=4.0)
    for _ in range(2):
        b.failed("a", 0.0)
    assert not b.locked("a", 0.0), "the first failures are free (a typo)"
    b.failed("a", 10.0)
    assert b.locked("a", 10.5) and not b.locked("a", 11.0) and not b.locked("b", 10.5)
    b.failed("a", 11.0)
    assert b.locked("a", 12.9) and not b.locked("a", 13.0), "the lock-out doubles"
    for _ in range(5):
        b.failed("a", 20.0)
    assert not b.locked("a", 24.0), "capped at max_s"
    b.succeeded("a")
    b.failed("a", 30.0)
    assert not b.locked("a", 30.0)


def test_backoff_on_a_real_server(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """After repeated wrong passwords a client is refused even with the right one; others are not."""
    users = {"operator": hash_password(PASSWORD, iterations=20_000)}

    def sec(name: str, password: str) -> ClientSecurity:
        return ClientSecurity(
            "Basic256Sha256", pki_dir=tmp_path / name, username="operator", password=password,
            pin_file=tmp_path / f"{name}.pin",
        )  # fmt: skip

    async def attempt(endpoint: str, s: ClientSecurity) -> str:
        client = ScadaClient(endpoint, tagmap, s)
        try:
            await client.connect(check_nodes=False)
        except ConfigError as err:
            return "BadUserAccessDenied" if "BadUserAccessDenied" in str(err) else str(err)
        await client.close()
        return "ok"

    async def main() -> list[str]:
        server = make_server(station, pki, users=users, allow_anonymous=False)
        async with server:
            assert server.user_manager is not None
            server.user_manager.backoff = LoginBackoff(free_failures=2, initial_s=30.0)
            out = [await attempt(server.endpoint, sec("mallory", "guess")) for _ in range(3)]
            out.append(await attempt(server.endpoint, sec("mallory", PASSWORD)))
            out.append(await attempt(server.endpoint, sec("operator", PASSWORD)))
        return out

    assert asyncio.run(main()) == ["BadUserAccessDenied"] * 4 + ["ok"]


def test_anonymous_only_on_loopback(tmp_path: Path) -> None:
    for ok in (
        "opc.tcp://127.0.0.1:4840",
        "opc.tcp://127.0.0.2:4841",
        "opc.tcp://localhost:4840",
        "opc.tcp://[::1]:4840",
    ):
        check_anonymous(ok, True)
    for bad in ("opc.tcp://0.0.0.0:4840", "opc.tcp://192.0.2.7:4840", "opc.tcp://plant.example:4840"):
        with pytest.raises(ConfigError, match="only allowed on a loopback endpoint"):
            ServerSecurity(tmp_path, allow_anonymous=True).check(bad)
        check_anonymous(bad, False)


# ---------------------------------------------------------------------------- hole 6: set-points
def test_station_rejects_bad_setpoints_and_keeps_the_last_good(
    station: Station, pki: Path, caplog: pytest.LogCaptureFixture
) -> None:
    d = ua.VariantType.Double
    max_hz = station.pumps[0].drive.max_freq_hz
    cases: list[tuple[str, ua.Variant, str]] = [
        ("FrequencySetpoint", ua.Variant(float("nan"), d), "BadOutOfRange"),
        ("FrequencySetpoint", ua.Variant(float("inf"), d), "BadOutOfRange"),
        ("FrequencySetpoint", ua.Variant(-5.0, d), "BadOutOfRange"),
        ("FrequencySetpoint", ua.Variant(1e9, d), "BadOutOfRange"),
        ("FrequencySetpoint", ua.Variant(max_hz + 0.5, d), "BadOutOfRange"),
        ("FrequencySetpoint", ua.Variant([40.0, 41.0], d), "BadTypeMismatch"),
        ("FrequencySetpoint", ua.Variant("40", ua.VariantType.String), "BadTypeMismatch"),
        ("PowerSetpoint", ua.Variant(float("nan"), d), "BadOutOfRange"),
        ("PowerSetpoint", ua.Variant(1.5, d), "BadOutOfRange"),
        ("PowerSetpoint", ua.Variant(-0.1, d), "BadOutOfRange"),
        ("PowerSetpoint", ua.Variant([0.5], d), "BadTypeMismatch"),
        ("PowerSetpoint", ua.Variant(True, ua.VariantType.Boolean), "BadTypeMismatch"),
    ]

    async def write(client: Client, names: list[str], values: list[ua.Variant]) -> list[str]:
        ids = [ua.NodeId.from_string(f"ns=2;s=Station.Pump1.{n}") for n in names]
        res = await client.uaclient.write_attributes(
            ids, [ua.DataValue(v) for v in values], ua.AttributeIds.Value
        )
        return [r.name for r in res]

    async def main() -> tuple[list[str], list[str], float, float, list[Any], list[Any]]:
        async with make_server(station, pki) as server:
            client = Client(server.endpoint)
            await client.connect()
            try:
                good = await write(
                    client, ["FrequencySetpoint", "PowerSetpoint"], [ua.Variant(42.0, d), ua.Variant(0.6, d)]
                )
                got = [(await write(client, [n], [v]))[0] for n, v, _ in cases]
                # One request, one bad and one good value: the good one is applied, the bad one not.
                mixed = await write(
                    client,
                    ["FrequencySetpoint", "PowerSetpoint"],
                    [ua.Variant(float("nan"), d), ua.Variant(0.7, d)],
                )
                shown = await client.get_node("ns=2;s=Station.Pump1.FrequencySetpoint").read_value()
            finally:
                await client.disconnect()
            return (
                good + mixed,
                got,
                float(server.setpoint_hz[0]),
                shown,
                list(server.rejected),
                server.writes,
            )

    # fmt: skip

    with caplog.at_level(logging.WARNING, logger="wetwell.service.opcua_server"):
        statuses, got, hz, shown, rejected, writes = asyncio.run(main())
    assert got == [c[2] for c in cases]
    assert statuses == ["Good", "Good", "BadOutOfRange", "Good"]
    assert hz == 42.0 and shown == 42.0, "the last good frequency stays in force and on the node"
    assert [w[2] for w in writes] == [42.0, 0.6, 0.7]
    assert len(rejected) == len(cases) + 1 and [r[3] for r in rejected[:-1]] == got
    assert sum("refused set-point" in r.message for r in caplog.records) == len(cases) + 1
