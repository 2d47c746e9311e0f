"""Which station the control service trusts: a folder of certificates, or a pinned fingerprint.

The service checks the certificate the server presents in its endpoint list *before* it
opens a secure channel, so an unknown server never receives the user's password (which
OPC UA encrypts with that very certificate):

* with ``--trusted-servers DIR`` the certificate must be one of the ``.der``/``.pem`` files
  in ``DIR`` (asyncua's :class:`~asyncua.crypto.validator.CertificateValidator` over a
  :class:`~asyncua.crypto.truststore.TrustStore`: trusted, in its validity period, with the
  server URI and key usages of a server);
* without it, on the first connection its SHA-256 fingerprint is written to the pin file
  beside the log (trust on first use), and every later connection must present the same
  certificate.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, replace
from pathlib import Path

from asyncua import ua
from asyncua.common.utils import ServiceError
from cryptography import x509
from cryptography.hazmat.primitives.serialization import Encoding

from wetwell.errors import ConfigError
from wetwell.service.log import utc_iso
from wetwell.service.security import ClientSecurity, server_validator, write_private


def fingerprint(cert: x509.Certificate) -> str:
    """``sha256:<hex>`` of the certificate's DER encoding."""
    return "sha256:" + hashlib.sha256(cert.public_bytes(Encoding.DER)).hexdigest()


def pin_path(log: Path) -> Path:
    """The pin file of a transition log: ``<log>.server-pin.json`` beside it."""
    return log.with_name(log.name + ".server-pin.json")


class UntrustedServer(ConfigError):
    """The server's certificate is not the station's; nothing was sent to it."""


@dataclass(frozen=True)
class ServerTrust:
    """The client's trust decision (one of the two sources must be given)."""

    trusted_dir: Path | None = None
    pin_file: Path | None = None

    async def check(self, cert: x509.Certificate, server: ua.ApplicationDescription, endpoint: str) -> str:
        """What admitted ``cert`` (for the log), or :class:`UntrustedServer`."""
        fp = fingerprint(cert)
        if self.trusted_dir is not None:
            validator = await server_validator(self.trusted_dir)
            try:
                await validator.validate(cert, server)
            except ServiceError as err:
                status = ua.StatusCode(err.code).name  # type: ignore[arg-type]
                raise UntrustedServer(
                    f"{endpoint}: the server's certificate ({fp}, {status}) is not in --trusted-servers "
                    f"{self.trusted_dir}; no credentials were sent. If this is the station, copy its "
                    f"<pki>/server_cert.der into that folder"
                ) from None
            return f"certificate {fp} in {self.trusted_dir}"
        if self.pin_file is None:
            raise ConfigError(
                "the client has neither --trusted-servers nor a pin file; cannot trust a server"
            )
        if self.pin_file.is_file():
            pinned = json.loads(self.pin_file.read_text())
            if pinned.get("sha256") != fp:
                raise UntrustedServer(
                    f"{endpoint}: the server presents certificate {fp}, but {pinned.get('sha256')} was "
                    f"pinned in {self.pin_file} on {pinned.get('pinned_utc')}; this may be another server "
                    f"posing as the station, so no credentials were sent. If the station's certificate was "
                    f"renewed, confirm {fp} with its administrator, then delete {self.pin_file} or give "
                    f"--trusted-servers"
                )
            return f"certificate {fp} matches the pin in {self.pin_file}"
        record = {"sha256": fp, "endpoint": endpoint, "subject": cert.subject.rfc4514_string()}
        record["pinned_utc"] = utc_iso()
        write_private(self.pin_file, (json.dumps(record, indent=1) + "\n").encode())
        return f"first use: certificate {fp} pinned in {self.pin_file}"


def with_pin(security: ClientSecurity, log: Path) -> ClientSecurity:
    """``security`` with the pin file beside ``log`` when it has neither a trust folder nor a pin."""
    if security.trusted_servers is not None or security.pin_file is not None:
        return security
    return replace(security, pin_file=pin_path(log))
