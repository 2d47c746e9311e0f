"""OPC UA security shared by the plant server and the control service.

* Certificates: self-signed application certificates made with ``asyncua.crypto.cert_gen``
  the first time a PKI folder is used, and reused afterwards (``<name>_cert.der`` and
  ``<name>_key.pem``). The application URI written into each certificate is the one the
  application announces, as OPC UA requires.
* Users: a :class:`PasswordUserManager` checks user name and password against salted
  PBKDF2-SHA256 hashes (:func:`hash_password`); plain passwords are never stored.
"""

from __future__ import annotations

import hashlib
import hmac
import os
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from asyncua.crypto import cert_gen
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from asyncua.server.user_managers import UserManager
from cryptography.x509.oid import ExtendedKeyUsageOID

from wetwell.errors import ConfigError

SERVER_URI = "urn:wetwell:plant-server"
CLIENT_URI = "urn:wetwell:control-service"
PASSWORD_ENV = "WETWELL_OPCUA_PASSWORD"
_ITERATIONS = 200_000


def hash_password(password: str, salt: bytes | None = None, iterations: int = _ITERATIONS) -> str:
    """``pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>`` of ``password``."""
    salt = os.urandom(16) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"pbkdf2_sha256${iterations}${salt.hex()}${digest.hex()}"


def check_password(password: str, stored: str) -> bool:
    try:
        algo, iterations, salt_hex, digest_hex = stored.split("$")
    except ValueError:
        return False
    if algo != "pbkdf2_sha256":
        return False
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), bytes.fromhex(salt_hex), int(iterations))
    return hmac.compare_digest(digest.hex(), digest_hex)


class PasswordUserManager(UserManager):
    """asyncua user manager: a known user with the right password is a ``User``, else refused."""

    def __init__(self, users: dict[str, str], allow_anonymous: bool = False) -> None:
        self._users = dict(users)
        self._allow_anonymous = allow_anonymous

    def get_user(
        self, iserver: Any, username: str | None = None, password: str | None = None, certificate: Any = None
    ) -> User | None:
        if username is None:
            # Anonymous tokens reach here only when the server offers them (--allow-anonymous).
            return User(role=UserRole.User) if self._allow_anonymous else None
        stored = self._users.get(username)
        if stored is None or password is None or not check_password(password, stored):
            return None
        return User(role=UserRole.User, name=username)


def load_users(path: str | Path) -> dict[str, str]:
    """A users file [YAML]: ``name: pbkdf2_sha256$...`` per line (see ``wetwell plant hash-password``)."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: users file not found")
    data = yaml.safe_load(p.read_text()) or {}
    if not isinstance(data, dict) or not all(isinstance(v, str) for v in data.values()):
        raise ConfigError(
            f"{p}: expected 'name: pbkdf2_sha256$...' entries; make hashes with `wetwell plant hash-password`"
        )
    bad = [k for k, v in data.items() if not v.startswith("pbkdf2_sha256$")]
    if bad:
        raise ConfigError(f"{p}: users {bad} have no pbkdf2_sha256 hash; plain passwords are not accepted")
    return {str(k): str(v) for k, v in data.items()}


@dataclass(frozen=True)
class CertPair:
    cert_der: Path
    key_pem: Path


async def client_validator(trusted: Path) -> CertificateValidator:
    """A validator that admits only the client certificates found in ``trusted``."""
    store = TrustStore([trusted], [])
    await store.load()
    options = CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_CLIENT
    return CertificateValidator(options, store)


async def ensure_certificate(pki_dir: str | Path, name: str, app_uri: str, server: bool) -> CertPair:
    """The application certificate and key in ``pki_dir``, generated when missing or invalid."""
    d = Path(pki_dir)
    d.mkdir(parents=True, exist_ok=True)
    pair = CertPair(d / f"{name}_cert.der", d / f"{name}_key.pem")
    use = [ExtendedKeyUsageOID.SERVER_AUTH] if server else [ExtendedKeyUsageOID.CLIENT_AUTH]
    await cert_gen.setup_self_signed_certificate(
        pair.key_pem, pair.cert_der, app_uri, socket.gethostname(), use, {"organizationName": "wetwell"}
    )
    return pair


@dataclass(frozen=True)
class ServerSecurity:
    """How the plant server admits clients.

    Sign & Encrypt with Basic256Sha256 is always offered (a certificate is generated in
    ``pki_dir``); users authenticate by name and password. The unencrypted endpoint and
    anonymous logins exist only with ``allow_anonymous`` (loopback tests and demos). With
    ``trusted_clients``, only clients whose certificate is in that folder may open a secure
    channel; without it any client certificate is accepted and the password is the gate.
    """

    pki_dir: Path
    users: dict[str, str] = field(default_factory=dict)
    allow_anonymous: bool = False
    trusted_clients: Path | None = None  # folder of trusted client certificates (.der/.pem)

    def check(self) -> None:
        if not self.users and not self.allow_anonymous:
            raise ConfigError(
                "the server has no users and anonymous access is off, so nobody could connect; "
                "give --user NAME (password from $WETWELL_OPCUA_PASSWORD) or --users FILE, or --allow-anonymous"
            )
        d = self.trusted_clients
        if d is not None and (
            not d.is_dir() or not any(p.suffix.lower() in {".der", ".pem"} for p in d.iterdir())
        ):
            raise ConfigError(
                f"--trusted-clients {d}: no .der/.pem client certificates there; copy each client's "
                f"<pki>/client_cert.der into it"
            )


@dataclass(frozen=True)
class ClientSecurity:
    """How the control service logs in.

    ``policy`` None connects without channel security (only to a server that allows it);
    "Basic256Sha256" signs and encrypts with a certificate from ``pki_dir``.
    """

    policy: str | None = None
    mode: str = "SignAndEncrypt"
    pki_dir: Path | None = None
    username: str | None = None
    password: str | None = None
