"""Closed loop against a real OPC UA server on loopback: the virtual station, the service, the log."""

from __future__ import annotations

import asyncio
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from service_helpers import SPEEDUP, LevelPolicy, make_server, rows

from wetwell.config import Station
from wetwell.errors import ConfigError
from wetwell.service.opcua_client import ScadaClient
from wetwell.service.runner import build_service
from wetwell.service.security import CLIENT_URI, ClientSecurity, ensure_certificate, hash_password
from wetwell.service.tags import TagMap


def test_200_steps_closed_loop(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """A policy under the supervisor drives the virtual station for 200 steps over OPC UA."""
    db = tmp_path / "log.sqlite"

    async def main() -> tuple[int, list[tuple[int, str, float]], np.ndarray]:
        async with make_server(station, pki) as server:
            service = build_service(
                station=station,
                tags=tagmap,
                policy=LevelPolicy(),
                log=db,
                endpoint=server.endpoint,
                steps=200,
                speedup=SPEEDUP,
            )
            n = await service.run()
            return n, list(server.writes), server.setpoint_hz.copy()

    n, writes, final_hz = asyncio.run(main())
    got = rows(db)
    assert n == 200 and len(got) == 200
    assert [r["step"] for r in got] == list(range(200))
    assert all(r["wrote"] == 1 for r in got), "set-points written every step"
    levels = np.array([r["level_m"] for r in got])
    lv = station.levels
    assert (levels >= lv.band_low_m).all() and (levels <= lv.band_high_m).all()
    kinds = [json.loads(r["written_json"])["kind"] for r in got]
    assert kinds.count("power_frac") >= 195, "the policy is in charge, not the fallback"
    assert sum(r["fallback"] for r in got) <= 5
    # Every logged command reached the server: one set-point per pump per step, plus the
    # rule control's last safe set-points written at shutdown.
    assert len(writes) == station.n_pumps * 201
    assert set(np.unique([node for _, node, _ in writes])) <= tagmap.writable_nodes
    # The last write is the rule control's last safe set-points; the station holds them (until
    # its own local watchdog hands the pumps to its rule control).
    last = writes[-station.n_pumps :]
    assert all(node.endswith("FrequencySetpoint") for _, node, _ in last)
    np.testing.assert_allclose(final_hz, [v for _, _, v in last])


def test_rules_policy_and_shadow_mode(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    async def main() -> tuple[int, int]:
        async with make_server(station, pki) as server:
            s1 = build_service(
                station=station,
                tags=tagmap,
                policy="rules",
                log=tmp_path / "rules.sqlite",
                endpoint=server.endpoint,
                steps=20,
                speedup=SPEEDUP,
            )
            await s1.run()
            before = len(server.writes)
            s2 = build_service(
                station=station,
                tags=tagmap,
                policy=LevelPolicy(),
                log=tmp_path / "shadow.sqlite",
                endpoint=server.endpoint,
                steps=20,
                speedup=SPEEDUP,
                shadow=True,
            )
            await s2.run()
            return before, len(server.writes)

    before, after = asyncio.run(main())
    ruled = rows(tmp_path / "rules.sqlite")
    assert len(ruled) == 20 and all(r["wrote"] for r in ruled)
    assert {json.loads(r["written_json"])["kind"] for r in ruled} == {"freq_hz"}
    assert before == station.n_pumps * 21
    shadow = rows(tmp_path / "shadow.sqlite")
    assert after == before, "shadow mode never writes"
    assert len(shadow) == 20 and not any(r["wrote"] for r in shadow)
    assert all(json.loads(r["proposed_json"])["kind"] == "power_frac" for r in shadow)


def test_missing_node_refused_at_start(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    reads = dict(tagmap.reads)
    reads["level_m"] = reads["level_m"].model_copy(update={"node": "ns=2;s=Station.NoSuchLevel"})
    broken = tagmap.model_copy(update={"reads": reads})

    async def main() -> None:
        async with make_server(station, pki) as server:
            service = build_service(
                station=station,
                tags=broken,
                policy="rules",
                log=tmp_path / "l.sqlite",
                endpoint=server.endpoint,
                steps=5,
            )
            await service.run()

    with pytest.raises(ConfigError, match=r"level_m = ns=2;s=Station\.NoSuchLevel \(BadNodeIdUnknown\)"):
        asyncio.run(main())
    assert rows(tmp_path / "l.sqlite") == []


def test_credentials_required(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    users = {"operator": hash_password("correct horse")}
    outcomes: dict[str, str] = {}

    async def attempt(server_endpoint: str, name: str, sec: ClientSecurity) -> None:
        service = build_service(
            station=station,
            tags=tagmap,
            policy="rules",
            log=tmp_path / f"{name}.sqlite",
            endpoint=server_endpoint,
            security=sec,
            steps=3,
            speedup=SPEEDUP,
        )
        try:
            await service.run()
            outcomes[name] = "ok"
        except ConfigError as err:
            outcomes[name] = str(err)

    async def main() -> None:
        async with make_server(station, pki, users=users, allow_anonymous=False) as server:
            ep = server.endpoint
            await attempt(ep, "nothing", ClientSecurity())
            await attempt(ep, "anonymous_encrypted", ClientSecurity("Basic256Sha256", pki_dir=pki))
            await attempt(
                ep,
                "wrong_password",
                ClientSecurity("Basic256Sha256", pki_dir=pki, username="operator", password="x"),
            )
            await attempt(
                ep,
                "good",
                ClientSecurity("Basic256Sha256", pki_dir=pki, username="operator", password="correct horse"),
            )

    asyncio.run(main())
    assert "no endpoint for this security setting" in outcomes["nothing"]
    assert "BadIdentityTokenRejected" in outcomes["anonymous_encrypted"]
    assert "BadUserAccessDenied" in outcomes["wrong_password"]
    assert outcomes["good"] == "ok"
    assert len(rows(tmp_path / "good.sqlite")) == 3


def test_client_certificate_trust_list(station: Station, tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """With --trusted-clients only listed certificates get a channel; the password alone is not enough."""
    users = {"operator": hash_password("pw")}
    trusted, client_pki, stranger_pki = tmp_path / "trusted", tmp_path / "client", tmp_path / "stranger"
    trusted.mkdir()
    sec = ClientSecurity(
        "Basic256Sha256",
        pki_dir=client_pki,
        username="operator",
        password="pw",
        pin_file=tmp_path / "server-pin.json",
    )

    async def main() -> tuple[str, int]:
        mine = await ensure_certificate(client_pki, "client", CLIENT_URI, server=False)
        other = await ensure_certificate(stranger_pki, "client", CLIENT_URI, server=False)
        shutil.copy(other.cert_der, trusted / "someone_else.der")
        server = make_server(station, pki, users=users, allow_anonymous=False, trusted_clients=trusted)
        async with server:
            client = ScadaClient(server.endpoint, tagmap, sec)
            try:
                await client.connect()
                refused = "connected"
            except ConfigError as err:
                refused = str(err)
            shutil.copy(mine.cert_der, trusted / "service.der")
            await server.restart_endpoint()
            await client.connect()
            n = len(await client.read())
            await client.close()
        return refused, n

    refused, n = asyncio.run(main())
    assert "does not trust this client's certificate" in refused
    assert n == len(tagmap.reads)
