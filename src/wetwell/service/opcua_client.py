"""The SCADA side of the control service: one OPC UA session, batched reads and writes.

:class:`ScadaClient` reads every tag of the map in one Read request (values, status and
source timestamps) and writes one command in one Write request, to the set-point nodes of
the map only. :meth:`ScadaClient.connect` refuses to start when a mapped node does not exist
or a set-point node is not writable. Connection loss surfaces as :class:`ScadaUnavailable`;
the service reconnects with :class:`Backoff` (it does not use asyncua's own reconnection, so
every loss and retry is visible in the service's log).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from asyncua import Client, ua
from asyncua.common.utils import ServiceError
from asyncua.crypto import security_policies, uacrypto
from cryptography import x509

from wetwell.control.base import PumpCommand
from wetwell.errors import ConfigError, WetwellError
from wetwell.service.security import (
    CLIENT_URI,
    ClientSecurity,
    check_endpoint,
    ensure_certificate,
    is_loopback,
)
from wetwell.service.tags import TagMap
from wetwell.service.trust import ServerTrust, UntrustedServer
from wetwell.service.validate import RawReading

_log = logging.getLogger(__name__)


#: Status codes that mean "you are not admitted" (retrying will not help).
_REFUSED = {
    "BadUserAccessDenied",
    "BadIdentityTokenRejected",
    "BadIdentityTokenInvalid",
    "BadSecurityPolicyRejected",
    "BadSecurityModeRejected",
    "BadCertificateUntrusted",
}


class ScadaUnavailable(Exception):
    """The server cannot be reached or the session broke (the service will reconnect)."""


class StationUnreachable(WetwellError):
    """The first connection did not succeed within ``--connect-timeout-s`` (exit status 3)."""


@dataclass
class Backoff:
    """Exponential backoff between reconnection attempts [wall s]."""

    initial_s: float = 0.2
    max_s: float = 10.0
    factor: float = 2.0
    next_s: float = 0.0

    def __post_init__(self) -> None:
        self.next_s = self.initial_s

    def failed(self) -> float:
        """The delay before the next attempt; grows until ``max_s``."""
        delay = self.next_s
        self.next_s = min(self.next_s * self.factor, self.max_s)
        return delay

    def succeeded(self) -> None:
        self.next_s = self.initial_s


def _to_s(ts: datetime | None) -> float | None:
    return None if ts is None else ts.timestamp()


class ScadaClient:
    """A tag-map-driven OPC UA client."""

    def __init__(
        self,
        endpoint: str,
        tagmap: TagMap,
        security: ClientSecurity,
        timeout_s: float = 2.0,
        on_event: Callable[[str, str], None] | None = None,
    ) -> None:
        self.endpoint = check_endpoint(endpoint)
        security.check()
        if security.policy is None and not is_loopback(endpoint):
            raise ConfigError(
                f"--endpoint {endpoint}: without --security the service cannot tell the station from an "
                f"impostor; an unencrypted connection is only allowed on loopback. Add "
                f"--security Basic256Sha256,SignAndEncrypt"
            )
        if security.policy is not None and security.trusted_servers is None and security.pin_file is None:
            raise ConfigError(
                "--security needs --trusted-servers DIR, or a log beside which to pin the server"
            )
        self.tagmap = tagmap
        self.security = security
        self.timeout_s = timeout_s
        self.on_event = on_event
        self.trust = ServerTrust(security.trusted_servers, security.pin_file)
        self.admitted: str | None = None  # why the server's certificate was trusted (last connection)
        self._client: Client | None = None
        self._read_names = list(tagmap.reads)
        self._read_ids = [ua.NodeId.from_string(tagmap.reads[n].node) for n in self._read_names]
        self._write_ids = {t.node: ua.NodeId.from_string(t.node) for t in tagmap.setpoints.values()}

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _event(self, kind: str, detail: str) -> None:
        if self.on_event is not None:
            self.on_event(kind, detail)

    async def _trusted_server_certificate(self, policy: Any, mode: ua.MessageSecurityMode) -> bytes:
        """The server's certificate from its endpoint list, once it is trusted (before any login)."""
        probe = Client(self.endpoint, timeout=self.timeout_s)
        try:
            endpoints = await probe.connect_and_get_server_endpoints()
            ep = Client.find_endpoint(endpoints, mode, policy.URI)
        except (TimeoutError, OSError) as err:
            raise ScadaUnavailable(f"{self.endpoint}: cannot fetch the server certificate: {err!r}") from err
        except ua.UaError as err:
            if "No matching endpoints" in str(err):
                raise ConfigError(
                    f"{self.endpoint}: the server offers no {policy.URI.rsplit('#', 1)[-1]} "
                    f"{mode.name} endpoint ({err})"
                ) from None
            raise ScadaUnavailable(f"{self.endpoint}: cannot fetch the server certificate: {err!r}") from err
        cert = uacrypto.x509_from_der(ep.ServerCertificate)
        if cert is None:
            raise UntrustedServer(
                f"{self.endpoint}: the server presents no certificate; no credentials were sent"
            )
        try:
            note = await self.trust.check(cert, ep.Server, self.endpoint)
        except UntrustedServer as err:
            self._event("server_refused", str(err))
            raise
        if note != self.admitted:
            self._event("server_trusted", note)
        self.admitted = note
        return bytes(uacrypto.der_from_x509(cert))

    async def connect(self, check_nodes: bool = True) -> None:
        """Open a session; with ``check_nodes``, verify every mapped node (ConfigError if not).

        With ``--security`` the server's certificate is checked against the trust folder or the
        pin first (:class:`~wetwell.service.trust.ServerTrust`); an untrusted server raises
        :class:`~wetwell.service.trust.UntrustedServer` before any credential leaves.
        """
        client = Client(self.endpoint, timeout=self.timeout_s)
        client.application_uri = CLIENT_URI
        client.name = client.description = "wetwell control service"
        sec = self.security
        if sec.policy is not None:
            if sec.pki_dir is None:
                raise ConfigError("--security needs --pki DIR for the client certificate")
            policy = getattr(security_policies, f"SecurityPolicy{sec.policy}", None)
            mode = getattr(ua.MessageSecurityMode, sec.mode, None)
            if policy is None or mode is None:
                raise ConfigError(
                    f"--security {sec.policy},{sec.mode}: unknown; use Basic256Sha256,SignAndEncrypt"
                )
            pair = await ensure_certificate(sec.pki_dir, "client", CLIENT_URI, server=False)
            server_der = await self._trusted_server_certificate(policy, mode)
            await client.set_security(
                policy, str(pair.cert_der), str(pair.key_pem), pair.passphrase, server_der, mode=mode
            )

            async def same_certificate(cert: x509.Certificate, _desc: ua.ApplicationDescription) -> None:
                # The CreateSession answer must carry the certificate checked above.
                if bytes(uacrypto.der_from_x509(cert)) != server_der:
                    raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)

            client.certificate_validator = same_certificate
        if sec.username is not None:
            client.set_user(sec.username)
            client.set_password(sec.password or "")
        try:
            await client.connect()
        except ua.uaerrors.UaStatusCodeError as err:
            name = type(err).__name__
            if name == "BadCertificateUntrusted" and sec.pki_dir is not None:
                raise ConfigError(
                    f"{self.endpoint}: the server does not trust this client's certificate; copy "
                    f"{sec.pki_dir / 'client_cert.der'} into the server's --trusted-clients folder"
                ) from None
            if name in _REFUSED:
                raise ConfigError(
                    f"{self.endpoint}: the server refused the login ({name}); give --user and the "
                    f"password in $WETWELL_OPCUA_PASSWORD, and --security Basic256Sha256,SignAndEncrypt"
                ) from None
            raise ScadaUnavailable(f"{self.endpoint}: {err!r}") from err
        except ua.UaError as err:
            if "No matching endpoints" in str(err):
                raise ConfigError(
                    f"{self.endpoint}: the server offers no endpoint for this security setting ({err}); "
                    f"use --security Basic256Sha256,SignAndEncrypt with --user (password in $WETWELL_OPCUA_PASSWORD)"
                ) from None
            raise ScadaUnavailable(f"{self.endpoint}: {err!r}") from err
        except (TimeoutError, OSError) as err:
            raise ScadaUnavailable(f"{self.endpoint}: {err!r}") from err
        self._client = client
        if check_nodes:
            try:
                await self._check_nodes()
            except BaseException:
                await self.close()
                raise

    async def _check_nodes(self) -> None:
        client = self._require()
        names = self._read_names + list(self.tagmap.setpoints)
        nodes = [client.get_node(i) for i in self._read_ids] + [
            client.get_node(i) for i in self._write_ids.values()
        ]
        try:
            classes = await client.read_attributes(nodes, ua.AttributeIds.NodeClass)
            access = await client.read_attributes(
                nodes[len(self._read_ids) :], ua.AttributeIds.UserAccessLevel
            )
        except (TimeoutError, OSError, ua.UaError) as err:
            raise ScadaUnavailable(f"{self.endpoint}: {err!r}") from err
        missing = [
            f"{name} = {node.nodeid.to_string()} ({dv.StatusCode.name if dv.StatusCode else '?'})"
            for name, node, dv in zip(names, nodes, classes, strict=True)
            if dv.StatusCode is not None and not dv.StatusCode.is_good()
        ]
        if missing:
            raise ConfigError(
                f"tag map names node(s) that do not exist on {self.endpoint}: {'; '.join(missing)}; "
                f"fix the node ids (browse the server, e.g. with an OPC UA client)"
            )
        locked = []
        for name, dv in zip(list(self.tagmap.setpoints), access, strict=True):
            level = dv.Value.Value if dv.Value is not None else 0
            if not (int(level or 0) & ua.AccessLevel.CurrentWrite.mask):
                locked.append(name)
        if locked:
            raise ConfigError(f"set-point node(s) {locked} are not writable for this user on {self.endpoint}")

    async def read(self) -> dict[str, RawReading]:
        """Every mapped signal in one request."""
        client = self._require()
        nodes = [client.get_node(i) for i in self._read_ids]
        try:
            dvs = await client.read_attributes(nodes, ua.AttributeIds.Value)
        except (TimeoutError, OSError, ua.UaError, ConnectionError) as err:
            raise ScadaUnavailable(f"read failed: {err!r}") from err
        out: dict[str, RawReading] = {}
        for name, dv in zip(self._read_names, dvs, strict=True):
            good = dv.StatusCode is None or dv.StatusCode.is_good()
            value: Any = dv.Value.Value if dv.Value is not None else None
            out[name] = RawReading(value, _to_s(dv.SourceTimestamp or dv.ServerTimestamp), good)
        return out

    async def write(self, command: PumpCommand) -> list[tuple[str, float]]:
        """Write ``command`` to its set-point nodes in one request; returns what was written."""
        client = self._require()
        plan = self.tagmap.writes(command)
        for node, _ in plan:  # belt and braces: only mapped set-points, ever
            if node not in self._write_ids:
                raise ConfigError(f"refusing to write {node}: not a set-point of the tag map")
        nodes = [client.get_node(self._write_ids[node]) for node, _ in plan]
        values = [ua.DataValue(ua.Variant(float(v), ua.VariantType.Double)) for _, v in plan]
        try:
            results = await client.uaclient.write_attributes(
                [n.nodeid for n in nodes], values, ua.AttributeIds.Value
            )
        except (TimeoutError, OSError, ua.UaError, ConnectionError) as err:
            raise ScadaUnavailable(f"write failed: {err!r}") from err
        bad = [(node, r.name) for (node, _), r in zip(plan, results, strict=True) if not r.is_good()]
        if bad:
            raise ScadaUnavailable(f"server rejected set-points: {bad}")
        return plan

    async def close(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(client.disconnect(), timeout=min(self.timeout_s, 1.0))

    def _require(self) -> Client:
        if self._client is None:
            raise ScadaUnavailable("not connected")
        return self._client
