"""OPC UA security shared by the plant server and the control service.

* Certificates: self-signed application certificates (``asyncua.crypto.cert_gen``) made the
  first time a PKI folder is used, and reused afterwards (``<name>_cert.der`` and
  ``<name>_key.pem``). The folder is created 0700 and both files 0600; an existing key or
  folder that group or others can read is refused with the ``chmod`` that fixes it. With a
  passphrase (``$WETWELL_PKI_PASSPHRASE``) new keys are written encrypted and existing ones
  are loaded with it. The application URI written into each certificate is the one the
  application announces, as OPC UA requires.
* Users: a :class:`PasswordUserManager` checks user name and password against salted
  PBKDF2-SHA256 hashes (:func:`hash_password`); plain passwords are never stored. An unknown
  user costs the same PBKDF2 work as a known one, the digests are compared in constant time,
  and a client (its application certificate) that keeps failing is locked out for a growing
  time (:class:`LoginBackoff`).
* Endpoints and credentials: a URL that carries a user name or password is refused
  (:func:`check_endpoint`), anonymous access only on a loopback endpoint
  (:func:`check_anonymous`), passwords only from the environment or a 0600 file
  (:func:`read_password`).
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import os
import socket
import stat
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import yaml
from asyncua.crypto import cert_gen, uacrypto
from asyncua.crypto.permission_rules import User, UserRole
from asyncua.crypto.truststore import TrustStore
from asyncua.crypto.validator import CertificateValidator, CertificateValidatorOptions
from asyncua.server.user_managers import UserManager
from cryptography import x509
from cryptography.hazmat.primitives import serialization
from cryptography.x509.oid import ExtendedKeyUsageOID

from wetwell.errors import ConfigError

SERVER_URI = "urn:wetwell:plant-server"
CLIENT_URI = "urn:wetwell:control-service"
PASSWORD_ENV = "WETWELL_OPCUA_PASSWORD"
PASSPHRASE_ENV = "WETWELL_PKI_PASSPHRASE"
_ITERATIONS = 200_000


# ---------------------------------------------------------------------------- passwords
def hash_password(password: str, salt: bytes | None = None, iterations: int = _ITERATIONS) -> str:
    """``pbkdf2_sha256$<iterations>$<salt hex>$<hash hex>`` of ``password``."""
    salt = os.urandom(16) if salt is None else salt
    digest = hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations)
    return f"pbkdf2_sha256${iterations}${salt.hex()}${digest.hex()}"


def _parse_hash(stored: str) -> tuple[int, bytes, bytes] | None:
    try:
        algo, iterations, salt_hex, digest_hex = stored.split("$")
        if algo != "pbkdf2_sha256":
            return None
        return int(iterations), bytes.fromhex(salt_hex), bytes.fromhex(digest_hex)
    except ValueError:
        return None


def check_password(password: str, stored: str) -> bool:
    """Whether ``password`` matches ``stored``; the digests are compared in constant time."""
    parsed = _parse_hash(stored)
    if parsed is None:
        return False
    iterations, salt, digest = parsed
    return hmac.compare_digest(hashlib.pbkdf2_hmac("sha256", password.encode(), salt, iterations), digest)


@dataclass
class LoginBackoff:
    """Per-client lock-out after repeated failed logins [wall s].

    The first ``free_failures`` failures cost nothing (a mistyped password); after that each
    failure locks the client out for ``initial_s`` doubling up to ``max_s``. A login during
    the lock-out is refused without checking the password, so an attacker learns nothing
    from it. A success clears the client's count.
    """

    free_failures: int = 3
    initial_s: float = 1.0
    max_s: float = 60.0
    _failures: dict[str, int] = field(default_factory=dict)
    _until: dict[str, float] = field(default_factory=dict)

    def locked(self, client: str, now_s: float) -> bool:
        return now_s < self._until.get(client, 0.0)

    def failed(self, client: str, now_s: float) -> None:
        k = self._failures.get(client, 0) + 1
        self._failures[client] = k
        if k > self.free_failures:
            delay = min(self.initial_s * 2.0 ** (k - self.free_failures - 1), self.max_s)
            self._until[client] = now_s + delay

    def succeeded(self, client: str) -> None:
        self._failures.pop(client, None)
        self._until.pop(client, None)


def client_key(certificate: Any) -> str:
    """The identity a login back-off is kept for: the SHA-256 of the client's certificate."""
    if certificate is None:
        return "no-certificate"
    der = certificate if isinstance(certificate, bytes) else uacrypto.der_from_x509(certificate)
    return hashlib.sha256(der).hexdigest()


class PasswordUserManager(UserManager):
    """asyncua user manager: a known user with the right password is a ``User``, else refused.

    An unknown user name (or a missing password) is checked against a dummy hash with the
    same iteration count, so a refusal takes the same time whether or not the name exists.
    """

    def __init__(
        self, users: dict[str, str], allow_anonymous: bool = False, backoff: LoginBackoff | None = None
    ) -> None:
        self._users = dict(users)
        self._allow_anonymous = allow_anonymous
        self.backoff = backoff or LoginBackoff()
        counts = sorted(p[0] for p in map(_parse_hash, self._users.values()) if p is not None)
        iterations = counts[len(counts) // 2] if counts else _ITERATIONS
        self._dummy = hash_password(os.urandom(16).hex(), iterations=iterations)
        self.refused = 0  # failed and locked-out logins, for the server's status

    def get_user(
        self, iserver: Any, username: str | None = None, password: str | None = None, certificate: Any = None
    ) -> User | None:
        if username is None:
            # Anonymous tokens reach here only when the server offers them (--allow-anonymous).
            return User(role=UserRole.User) if self._allow_anonymous else None
        who = client_key(certificate)
        now = time.monotonic()
        if self.backoff.locked(who, now):
            self.refused += 1
            return None
        stored = self._users.get(username)
        ok = check_password(password or "", stored if stored is not None else self._dummy)
        if not ok or stored is None or password is None:
            self.backoff.failed(who, now)
            self.refused += 1
            return None
        self.backoff.succeeded(who)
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


def read_password(user: str | None, password_file: Path | None = None) -> str | None:
    """The password of ``user``: from ``password_file`` (mode 0600 or stricter) or ``$WETWELL_OPCUA_PASSWORD``.

    Never from the command line or the endpoint URL (both are visible in ``ps``).
    """
    if user is None:
        if password_file is not None:
            raise ConfigError("--password-file needs --user NAME")
        return None
    if password_file is not None:
        check_private_file(password_file, "password file")
        text = password_file.read_text()
        return text[:-1] if text.endswith("\n") else text
    pw = os.environ.get(PASSWORD_ENV)
    if pw is None:
        raise ConfigError(
            f"--user {user}: put the password in ${PASSWORD_ENV} or in a file given with --password-file "
            f"(mode 0600); never on the command line"
        )
    return pw


# ---------------------------------------------------------------------------- endpoints
def _host(endpoint: str) -> str:
    return urlsplit(endpoint).hostname or ""


def check_endpoint(endpoint: str) -> str:
    """``endpoint`` if it carries no user name or password, else a ConfigError that does not repeat them."""
    parts = urlsplit(endpoint)
    if parts.scheme != "opc.tcp":
        raise ConfigError(f"--endpoint: expected opc.tcp://HOST:PORT, got scheme {parts.scheme!r}")
    if "@" in parts.netloc:
        shown = f"opc.tcp://***@{parts.netloc.rsplit('@', 1)[1]}"
        raise ConfigError(
            f"--endpoint {shown}: the URL carries a user name or password, which would be visible in `ps` "
            f"and stored in the log; give --user NAME and the password in ${PASSWORD_ENV} or --password-file"
        )
    return endpoint


def is_loopback(endpoint: str) -> bool:
    """Whether the endpoint's host is a loopback address (127.0.0.0/8, ::1) or ``localhost``."""
    host = _host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_anonymous(endpoint: str, allow_anonymous: bool) -> None:
    """Anonymous, unencrypted access is for loopback tests and demos only."""
    if allow_anonymous and not is_loopback(endpoint):
        raise ConfigError(
            f"--allow-anonymous on {endpoint}: anonymous, unencrypted access is only allowed on a loopback "
            f"endpoint (127.0.0.1, ::1, localhost); drop --allow-anonymous and give --user or --users"
        )


# ---------------------------------------------------------------------------- key files
def check_private_file(path: Path, what: str) -> None:
    """Refuse a secret file that group or others may read or write."""
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise ConfigError(
            f"{path}: {what} has mode {mode:04o}, readable by others; run `chmod 600 {path}` "
            f"(and check nobody copied it)"
        )


def private_dir(path: Path) -> Path:
    """``path`` as a folder only its owner can enter: created 0700, an existing looser one refused."""
    if not path.exists():
        path.mkdir(parents=True, mode=0o700)
        os.chmod(path, 0o700)  # mkdir's mode is masked by the umask
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        raise ConfigError(
            f"{path}: the PKI folder has mode {mode:04o}, open to others; run `chmod 700 {path}`"
        )
    return path


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to a new file created 0600 (never readable by others, even for an instant)."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


@dataclass(frozen=True)
class CertPair:
    cert_der: Path
    key_pem: Path
    passphrase: str | None = field(default=None, repr=False)


def passphrase_from_env() -> str | None:
    return os.environ.get(PASSPHRASE_ENV) or None


async def ensure_certificate(
    pki_dir: str | Path, name: str, app_uri: str, server: bool, passphrase: str | None = None
) -> CertPair:
    """The application certificate and key in ``pki_dir``, generated when missing or invalid.

    ``passphrase`` (default ``$WETWELL_PKI_PASSPHRASE``) encrypts a new key and decrypts an
    existing one. A key that others may read, or a PKI folder they may enter, is refused.
    """
    d = private_dir(Path(pki_dir))
    passphrase = passphrase if passphrase is not None else passphrase_from_env()
    pair = CertPair(d / f"{name}_cert.der", d / f"{name}_key.pem", passphrase)
    use = [ExtendedKeyUsageOID.SERVER_AUTH] if server else [ExtendedKeyUsageOID.CLIENT_AUTH]
    if pair.key_pem.is_file():
        check_private_file(pair.key_pem, "private key")
        try:
            key = serialization.load_pem_private_key(
                pair.key_pem.read_bytes(), password=passphrase.encode() if passphrase else None
            )
        except (TypeError, ValueError) as err:
            raise ConfigError(
                f"{pair.key_pem}: cannot load the private key ({err}); an encrypted key needs its "
                f"passphrase in ${PASSPHRASE_ENV}"
            ) from None
        renew = not pair.cert_der.is_file()
    else:
        key = cert_gen.generate_private_key()
        encryption = (
            serialization.BestAvailableEncryption(passphrase.encode())
            if passphrase
            else serialization.NoEncryption()
        )
        write_private(
            pair.key_pem,
            key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, encryption),
        )
        renew = True
    host = socket.gethostname()
    if not renew:
        cert = x509.load_der_x509_certificate(pair.cert_der.read_bytes())
        # check_certificate is True when the certificate must be renewed (expired, wrong URI, ...)
        renew = bool(uacrypto.check_certificate(cert, app_uri, host)) or (
            cert.public_key().public_numbers() != key.public_key().public_numbers()  # type: ignore[union-attr]
        )
    if renew:
        cert = cert_gen.generate_self_signed_app_certificate(
            key,  # type: ignore[arg-type]
            app_uri,
            {"organizationName": "wetwell"},
            [x509.UniformResourceIdentifier(app_uri), x509.DNSName(host)],
            extended=use,
            days=365,
        )
        write_private(pair.cert_der, cert.public_bytes(serialization.Encoding.DER))
    return pair


# ---------------------------------------------------------------------------- peers
async def client_validator(trusted: Path) -> CertificateValidator:
    """A validator that admits only the client certificates found in ``trusted``."""
    store = TrustStore([trusted], [])
    await store.load()
    options = CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_CLIENT
    return CertificateValidator(options, store)


async def server_validator(trusted: Path) -> CertificateValidator:
    """A validator that admits only the server certificates found in ``trusted``."""
    store = TrustStore([trusted], [])
    await store.load()
    options = CertificateValidatorOptions.TRUSTED_VALIDATION | CertificateValidatorOptions.PEER_SERVER
    return CertificateValidator(options, store)


def has_certificates(d: Path) -> bool:
    return d.is_dir() and any(p.suffix.lower() in {".der", ".pem"} for p in d.iterdir())


@dataclass(frozen=True)
class ServerSecurity:
    """How the plant server admits clients.

    Sign & Encrypt with Basic256Sha256 is always offered (a certificate is generated in
    ``pki_dir``); users authenticate by name and password. The unencrypted endpoint and
    anonymous logins exist only with ``allow_anonymous``, on a loopback endpoint (tests and
    demos). With ``trusted_clients``, only clients whose certificate is in that folder may
    open a secure channel; without it any client certificate is accepted and the password is
    the gate.
    """

    pki_dir: Path
    users: dict[str, str] = field(default_factory=dict, repr=False)
    allow_anonymous: bool = False
    trusted_clients: Path | None = None  # folder of trusted client certificates (.der/.pem)

    def check(self, endpoint: str | None = None) -> None:
        if endpoint is not None:
            check_endpoint(endpoint)
            check_anonymous(endpoint, self.allow_anonymous)
        if not self.users and not self.allow_anonymous:
            raise ConfigError(
                "the server has no users and anonymous access is off, so nobody could connect; "
                f"give --user NAME (password from ${PASSWORD_ENV}) or --users FILE, or --allow-anonymous"
            )
        d = self.trusted_clients
        if d is not None and not has_certificates(d):
            raise ConfigError(
                f"--trusted-clients {d}: no .der/.pem client certificates there; copy each client's "
                f"<pki>/client_cert.der into it"
            )


@dataclass(frozen=True)
class ClientSecurity:
    """How the control service logs in, and which servers it trusts.

    ``policy`` None connects without channel security (only to a server that allows it, and
    never with a password); "Basic256Sha256" signs and encrypts with a certificate from
    ``pki_dir``. The server's certificate must be in ``trusted_servers`` or, without that
    folder, match the fingerprint pinned in ``pin_file`` on the first connection (trust on
    first use); an unknown server is refused before any credential is sent.
    """

    policy: str | None = None
    mode: str = "SignAndEncrypt"
    pki_dir: Path | None = None
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    trusted_servers: Path | None = None
    pin_file: Path | None = None

    def check(self) -> None:
        if self.username is not None and self.policy is None:
            raise ConfigError(
                f"--user {self.username} without --security: a password is never sent over an unencrypted "
                f"channel; add --security Basic256Sha256,SignAndEncrypt"
            )
        d = self.trusted_servers
        if d is not None and not has_certificates(d):
            raise ConfigError(
                f"--trusted-servers {d}: no .der/.pem server certificates there; copy the station's "
                f"<pki>/server_cert.der into it"
            )
