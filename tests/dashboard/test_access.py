"""Access: loopback open; any other address needs a login (PBKDF2 users file) and HTTPS.

The live test serves on 127.0.0.2 — another loopback alias, which the dashboard treats
like a network address — over HTTPS with a certificate made here, and checks with real
HTTP requests that a wrong password is refused and the right one admits.
"""

from __future__ import annotations

import datetime as dt
import http.cookiejar
import ipaddress
import json
import ssl
import subprocess
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from dashboard_helpers import Dashboard, free_port

from wetwell.config import Station
from wetwell.dashboard.access import access_policy, parse_listen
from wetwell.dashboard.commands import WETWELL
from wetwell.dashboard.synthetic import write_synthetic_log
from wetwell.errors import ConfigError
from wetwell.service.security import hash_password

HOST = "127.0.0.2"


def self_signed(folder: Path, host: str) -> tuple[Path, Path]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, host)])
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=1))
        .add_extension(
            x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address(host))]), critical=False
        )
        .sign(key, hashes.SHA256())
    )
    c, k = folder / "cert.pem", folder / "key.pem"
    c.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    k.write_bytes(
        key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
    )
    return c, k


@pytest.fixture()
def users_file(tmp_path: Path) -> Path:
    f = tmp_path / "users.yaml"
    f.write_text(f"operator: {hash_password('right-password', iterations=20_000)}\n")
    return f


def test_policy_refusals(tmp_path: Path, users_file: Path) -> None:
    assert access_policy("127.0.0.1", None, None, None, False).login is False
    with pytest.raises(ConfigError, match="needs a login; give --users"):
        access_policy("0.0.0.0", None, None, None, False)
    with pytest.raises(ConfigError, match="unencrypted.*--tls-cert.*--insecure"):
        access_policy(HOST, users_file, None, None, False)
    pol = access_policy(HOST, users_file, None, None, True)
    assert pol.login and not pol.tls
    with pytest.raises(ConfigError, match="go together"):
        access_policy(HOST, users_file, tmp_path / "c.pem", None, False)
    plain = tmp_path / "plain.yaml"
    plain.write_text("operator: hunter2\n")
    with pytest.raises(ConfigError, match="no pbkdf2_sha256 hash"):
        access_policy(HOST, plain, None, None, True)
    assert parse_listen("[::1]:8080") == ("::1", 8080)
    with pytest.raises(ConfigError, match="expected HOST:PORT"):
        parse_listen("8080")
    with pytest.raises(ConfigError, match="not an IP address"):
        parse_listen("control-room:8080")


def test_cli_refuses_plain_http_off_loopback(tmp_path: Path, users_file: Path, station: Station) -> None:
    log = write_synthetic_log(tmp_path / "log.sqlite", station, 10, np.random.default_rng(0))
    out = subprocess.run(
        [
            *WETWELL,
            "dashboard",
            "--log",
            str(log),
            "--listen",
            f"{HOST}:{free_port(HOST)}",
            "--users",
            str(users_file),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 2
    assert "refusing to send passwords" in out.stderr and "Traceback" not in out.stderr


def test_login_over_https_refuses_a_wrong_password(
    tmp_path: Path, users_file: Path, station: Station
) -> None:
    log = write_synthetic_log(tmp_path / "log.sqlite", station, 30, np.random.default_rng(0))
    cert, key = self_signed(tmp_path, HOST)
    ctx = ssl.create_default_context(cafile=str(cert))
    port = free_port(HOST)
    url = f"https://{HOST}:{port}/"
    dash = Dashboard(
        ["--log", str(log), "--listen", f"{HOST}:{port}", "--users", str(users_file),
         "--tls-cert", str(cert), "--tls-key", str(key)],
        url, tmp_path, context=ctx,
    )  # fmt: skip
    try:
        jar = http.cookiejar.CookieJar()

        class NoRedirect(urllib.request.HTTPRedirectHandler):
            def redirect_request(self, *args, **kwargs):  # type: ignore[no-untyped-def]
                return None

        opener = urllib.request.build_opener(
            urllib.request.HTTPSHandler(context=ctx), urllib.request.HTTPCookieProcessor(jar), NoRedirect()
        )

        def status(path: str, form: dict[str, str] | None = None) -> tuple[int, bytes]:
            data = urllib.parse.urlencode(form).encode() if form is not None else None
            try:
                with opener.open(url + path.lstrip("/"), data=data, timeout=10) as resp:
                    return resp.status, resp.read()
            except urllib.error.HTTPError as err:
                return err.code, err.read()

        assert status("/api/now")[0] == 401
        assert status("/")[0] == 303  # to the login page
        code, body = status("/login", {"username": "operator", "password": "wrong-password"})
        assert code == 401 and b"Wrong user name or password" in body
        assert not list(jar), "no session for a wrong password"
        assert status("/api/now")[0] == 401
        assert status("/login", {"username": "intruder", "password": "right-password"})[0] == 401
        code, _ = status("/login", {"username": "operator", "password": "right-password"})
        assert code == 303
        (cookie,) = list(jar)
        assert cookie.secure
        code, body = status("/api/now")
        assert code == 200 and json.loads(body)["now"]["step"] == 29
        assert status("/logout")[0] == 303
        assert status("/api/now")[0] == 401
    finally:
        dash.stop()
