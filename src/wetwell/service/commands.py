"""CLI of the operational stage: ``wetwell plant serve`` and ``wetwell control run``.

and ``wetwell control finetune`` (continuous learning, :mod:`wetwell.service.finetune`).
"""

from __future__ import annotations

import asyncio
import contextlib
import getpass
import os
import signal
from pathlib import Path

import numpy as np
import typer
from rich.console import Console

from wetwell.config import default_station_path, load_station

console = Console(stderr=True)

_PKI_HELP = "folder of this application's certificate and key (generated on first use)"


def _password(user: str | None, password_file: Path | None = None) -> str | None:
    from wetwell.service.security import read_password

    return read_password(user, password_file)


_PASSWORD_FILE_HELP = "file holding the password (mode 0600); default $WETWELL_OPCUA_PASSWORD"


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    plant_app = typer.Typer(help="The virtual station behind an OPC UA server.", no_args_is_help=True)
    control_app = typer.Typer(
        help="The control service that drives a station over OPC UA.", no_args_is_help=True
    )
    app.add_typer(plant_app, name="plant")
    app.add_typer(control_app, name="control")

    @plant_app.command("serve")
    def serve_cmd(
        station_path: Path = typer.Option(default_station_path(), "--station", help="station file [YAML]"),
        endpoint: str = typer.Option("opc.tcp://127.0.0.1:4840", "--endpoint", help="where to listen"),
        speedup: float = typer.Option(1.0, "--speedup", help="station seconds per wall second"),
        pki: Path = typer.Option(Path("pki"), "--pki", help=_PKI_HELP),
        user: str | None = typer.Option(None, "--user", help="a user; password from $WETWELL_OPCUA_PASSWORD"),
        password_file: Path | None = typer.Option(None, "--password-file", help=_PASSWORD_FILE_HELP),
        users: Path | None = typer.Option(None, "--users", help="users file: name: pbkdf2_sha256$... [YAML]"),
        allow_anonymous: bool = typer.Option(
            False,
            "--allow-anonymous",
            help="also offer an unencrypted endpoint and anonymous login (loopback endpoints only)",
        ),
        trusted_clients: Path | None = typer.Option(
            None,
            "--trusted-clients",
            help="folder of client certificates to admit (default: any, password decides)",
        ),
        seed: int = typer.Option(0, "--seed", help="seed of the intake generator"),
        local_timeout_steps: int = typer.Option(
            3,
            "--local-timeout-steps",
            help="steps without set-points before the station's local rules take over",
        ),
        initial_level_m: float | None = typer.Option(None, "--initial-level", help="start level [m]"),
    ) -> None:
        """Run the virtual station in real or accelerated time behind an OPC UA server."""
        from wetwell.control.rules import RuleController
        from wetwell.service.opcua_server import PlantServer
        from wetwell.service.security import ServerSecurity, hash_password, load_users
        from wetwell.station.plant import VirtualStation

        station = load_station(station_path)
        table = load_users(users) if users is not None else {}
        pw = _password(user, password_file)
        if user is not None and pw is not None:
            table[user] = hash_password(pw)
        security = ServerSecurity(pki, table, allow_anonymous, trusted_clients)
        server = PlantServer(
            station,
            VirtualStation(station),
            endpoint,
            security,
            speedup=speedup,
            rng=np.random.default_rng(seed),
            local_controller=RuleController(),
            local_timeout_steps=local_timeout_steps,
            initial_level_m=initial_level_m,
        )

        async def main() -> None:
            stop = asyncio.Event()
            loop = asyncio.get_running_loop()
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop.set)
            async with server:
                mode = (
                    "anonymous allowed"
                    if allow_anonymous
                    else f"{len(table)} user(s), Basic256Sha256 Sign&Encrypt"
                )
                console.print(f"[green]serving[/] {station.name} on {endpoint} at ×{speedup:g} ({mode})")
                await stop.wait()
            console.print(f"stopped after {server.step_count} steps")

        asyncio.run(main())

    @plant_app.command("hash-password")
    def hash_cmd(user: str = typer.Argument(..., help="user name")) -> None:
        """Print a users-file line for USER (password from $WETWELL_OPCUA_PASSWORD or a prompt)."""
        from wetwell.service.security import hash_password

        pw = os.environ.get("WETWELL_OPCUA_PASSWORD") or getpass.getpass(f"password for {user}: ")
        typer.echo(f"{user}: {hash_password(pw)}")

    @control_app.command("run")
    def run_cmd(
        endpoint: str = typer.Option(..., "--endpoint", help="the station's OPC UA endpoint"),
        tags: Path = typer.Option(..., "--tags", help="tag map [YAML], e.g. stations/default.tags.yaml"),
        policy: str = typer.Option(
            ..., "--policy", help="'rules', 'mpc' (with --emulator), or a policy folder / training run folder"
        ),
        emulator: Path | None = typer.Option(
            None, "--emulator", help="--policy mpc: the emulator folder it plans on (`wetwell emulator fit`)"
        ),
        log: Path = typer.Option(..., "--log", help="transition log [SQLite]; resumed when it exists"),
        station_path: Path = typer.Option(default_station_path(), "--station", help="station file [YAML]"),
        shadow: bool = typer.Option(False, "--shadow", help="compute and log, never write"),
        steps: int | None = typer.Option(
            None, "--steps", help="stop after N steps (default: run until stopped)"
        ),
        speedup: float = typer.Option(
            1.0, "--speedup", help="the virtual station's speed-up (1 on a real plant)"
        ),
        forecaster: Path | None = typer.Option(
            None, "--forecaster", help="intake model folder (forecast fit)"
        ),
        security: str | None = typer.Option(
            None, "--security", help="e.g. Basic256Sha256,SignAndEncrypt (needs --pki); default: none"
        ),
        pki: Path = typer.Option(Path("pki-client"), "--pki", help=_PKI_HELP),
        user: str | None = typer.Option(None, "--user", help="login; password from $WETWELL_OPCUA_PASSWORD"),
        password_file: Path | None = typer.Option(None, "--password-file", help=_PASSWORD_FILE_HELP),
        trusted_servers: Path | None = typer.Option(
            None,
            "--trusted-servers",
            help="folder of station certificates to trust (default: pin the first one, beside the log)",
        ),
        connect_timeout_s: float = typer.Option(
            60.0,
            "--connect-timeout-s",
            help="give up (exit status 3) if the first connection takes longer [s]",
        ),
        watchdog_s: float = typer.Option(10.0, "--watchdog-s", help="a step hanging longer is cancelled [s]"),
        quiet: bool = typer.Option(False, "--quiet", help="no per-step status lines"),
        history: Path | None = typer.Option(
            None,
            "--history",
            help="SCADA export (the station's format, or the canonical record) that fills the forecast window",
        ),
    ) -> None:
        """Run the control service: read, validate, forecast, act, supervise, write, log."""
        from wetwell.service.loop import install_signal_handlers
        from wetwell.service.opcua_client import StationUnreachable
        from wetwell.service.runner import build_service
        from wetwell.service.security import ClientSecurity, check_endpoint

        policy_name, mode = (None, "SignAndEncrypt")
        if security:
            parts = [p.strip() for p in security.split(",")]
            policy_name = parts[0]
            mode = parts[1] if len(parts) > 1 else mode
        check_endpoint(endpoint)
        client_sec = ClientSecurity(
            policy_name, mode, pki, user, _password(user, password_file), trusted_servers=trusted_servers
        )
        station = load_station(station_path)

        async def main() -> int:
            service = build_service(
                station=station,
                tags=tags,
                policy=policy,
                log=log,
                endpoint=endpoint,
                security=client_sec,
                shadow=shadow,
                steps=steps,
                speedup=speedup,
                forecaster=forecaster,
                watchdog_s=watchdog_s,
                history=history,
                connect_timeout_s=connect_timeout_s,
                emulator=emulator,
            )
            console.print(f"forecast window: {service.history_note}")
            install_signal_handlers(service)
            reporter = None if quiet else asyncio.create_task(_report(service))
            try:
                return await service.run()
            finally:
                if reporter is not None:
                    reporter.cancel()
                    with contextlib.suppress(asyncio.CancelledError):
                        await reporter

        try:
            n = asyncio.run(main())
        except StationUnreachable as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(3) from None
        console.print(f"[green]done[/]: {n} steps logged to {log}")

    @control_app.command("finetune")
    def finetune_cmd(
        log: Path = typer.Option(..., "--log", help="transition log of `control run` [SQLite]"),
        policy: Path = typer.Option(..., "--policy", help="the running policy (folder or run folder)"),
        emulator: Path = typer.Option(..., "--emulator", help="the running emulator folder"),
        out: Path = typer.Option(..., "--out", help="folder: promotion.json always, policy/ if promoted"),
        station_path: Path = typer.Option(default_station_path(), "--station", help="station file [YAML]"),
        tags: Path | None = typer.Option(None, "--tags", help="tag map of the logged run [YAML]"),
        history: Path | None = typer.Option(
            None, "--history", help="older SCADA record (canonical schema) put before the log"
        ),
        iterations: int = typer.Option(50, "--iterations", help="PPO iterations to continue"),
        seed: int = typer.Option(0, "--seed"),
        min_days: float = typer.Option(7.0, "--min-days", help="complete logged days required [d]"),
    ) -> None:
        """Refit the emulator on the log, continue PPO, promote only if no worse (alarms, then energy)."""
        import json

        from wetwell.errors import WetwellError
        from wetwell.service.finetune import finetune
        from wetwell.service.tags import default_tagmap_path, load_tagmap

        try:
            station = load_station(station_path)
            tagmap = load_tagmap(tags or default_tagmap_path(), station)
            res = finetune(
                log,
                policy,
                emulator,
                out,
                station,
                tagmap,
                history=history,
                iterations=iterations,
                seed=seed,
                min_days=min_days,
                progress=lambda msg: console.print(f"[cyan]finetune[/]: {msg}"),
            )
        except WetwellError as err:
            typer.echo(f"error: {err}", err=True)
            raise typer.Exit(2) from None
        d = res.decision
        typer.echo(json.dumps({k: d[k] for k in ("promoted", "reason", "running", "candidate")}))

    @control_app.command("live")
    def live_cmd(
        demo: Path = typer.Option(Path("demo-out"), "--demo", help="folder `wetwell demo` wrote"),
        out: Path | None = typer.Option(
            None, "--out", help="where live.json and live.sqlite go (default DEMO/live)"
        ),
        station_path: Path = typer.Option(default_station_path(), "--station", help="station file [YAML]"),
        days: float = typer.Option(2.0, "--days", help="test days served through the OPC UA loop [d]"),
        speedup: float = typer.Option(600.0, "--speedup", help="station seconds per wall second"),
        policy: Path | None = typer.Option(
            None, "--policy", help="run folder of the agent (default DEMO/runs/probabilistic)"
        ),
    ) -> None:
        """The demo's probabilistic agent runs the served test days through OPC UA; figures beside the evaluation's."""
        import json

        from wetwell.service.live import run_live

        doc = run_live(
            demo,
            out or demo / "live",
            load_station(station_path),
            days=days,
            speedup=speedup,
            policy=policy,
            progress=lambda msg: console.print(f"[cyan]live[/]: {msg}"),
        )
        keys = ("alarm_records", "energy_mwh", "starts_per_day", "level_mean_m")
        typer.echo(f"policy in charge: {doc['policy_in_charge_share']:.1%} of {doc['steps']} steps")
        typer.echo(f"takeovers: {json.dumps(doc['takeover_reasons'])}")
        for name in (
            "live",
            "evaluation_path_supervised",
            "evaluation_path_unsupervised",
            "evaluation_path_rules",
        ):
            typer.echo(f"{name}: " + ", ".join(f"{k} {doc[name][k]}" for k in keys))


async def _report(service: object) -> None:
    """One status line every few seconds: step, level, who is in control and why."""
    from wetwell.service.loop import ControlService

    assert isinstance(service, ControlService)
    while True:
        await asyncio.sleep(2.0)
        d = service.last_decision
        if d is None:
            continue
        who = "fallback (rules)" if d.fallback else service.config.policy
        reason = "; ".join(d.reasons) or "-"
        level = service.log.next_step
        console.print(f"step {d.step} (logged {level}): {who}; {reason}")
