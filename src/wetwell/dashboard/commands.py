"""CLI: ``wetwell dashboard`` — the operator's read-only browser view of a transition log.

``--demo`` also starts the virtual station's OPC UA server and the control service as two
child processes (``wetwell plant serve`` and ``wetwell control run``), so one command shows
the demo station live; the dashboard itself always runs in a process of its own.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import typer
from rich.console import Console

from wetwell.config import default_station_path, load_station
from wetwell.errors import ConfigError

console = Console(stderr=True)

# The CLI as a child process, without relying on the console script being on PATH.
WETWELL = [sys.executable, "-c", "import sys; sys.argv[0] = 'wetwell'; from wetwell.cli import main; main()"]


def forecast_quantiles(model_dir: Path | None) -> list[float] | None:
    """The quantile levels of a saved forecaster (``forecaster.json``), to label the fan."""
    if model_dir is None:
        return None
    f = model_dir / "forecaster.json"
    if not f.is_file():
        raise ConfigError(
            f"--forecaster {model_dir}: no forecaster.json; give the folder `wetwell forecast fit` wrote"
        )
    q = json.loads(f.read_text()).get("quantiles")
    return [float(x) for x in q] if isinstance(q, list) else None


def register(app: typer.Typer) -> None:
    """Add ``wetwell dashboard`` to ``app``."""

    @app.command("dashboard")
    def dashboard_cmd(
        log: Path | None = typer.Option(None, "--log", help="transition log of `control run` [SQLite]"),
        station_path: Path = typer.Option(default_station_path(), "--station", help="station file [YAML]"),
        report: Path | None = typer.Option(None, "--report", help="report folder of `wetwell evaluate`"),
        listen: str = typer.Option(
            "127.0.0.1:8080", "--listen", help="HOST:PORT; off loopback needs a login"
        ),
        users: Path | None = typer.Option(
            None, "--users", help="users file (PBKDF2 hashes, as the OPC UA server)"
        ),
        tls_cert: Path | None = typer.Option(None, "--tls-cert", help="HTTPS certificate [PEM]"),
        tls_key: Path | None = typer.Option(None, "--tls-key", help="HTTPS private key [PEM]"),
        insecure: bool = typer.Option(False, "--insecure", help="allow plain HTTP off the loopback address"),
        poll_s: float = typer.Option(2.0, "--poll-s", help="how often the page asks for new steps [s]"),
        window_h: float = typer.Option(6.0, "--window-h", help="hours of the live charts [h]"),
        forecaster: Path | None = typer.Option(
            None, "--forecaster", help="forecaster folder: labels the fan's quantiles (the log has none)"
        ),
        demo: bool = typer.Option(False, "--demo", help="also run the virtual station and the rule service"),
        speedup: float = typer.Option(60.0, "--speedup", help="--demo: station seconds per wall second"),
        policy: str = typer.Option("rules", "--policy", help="--demo: the service's --policy"),
        opcua_port: int = typer.Option(4840, "--opcua-port", help="--demo: the station server's port"),
    ) -> None:
        """Serve a read-only dashboard of a transition log (and, with --demo, a live demo station)."""
        import uvicorn

        from wetwell.dashboard.access import access_policy, parse_listen
        from wetwell.dashboard.app import create_app
        from wetwell.dashboard.store import LogReader

        if poll_s <= 0 or window_h <= 0:
            raise ConfigError(f"--poll-s ({poll_s}) and --window-h ({window_h}) must be positive")
        host, port = parse_listen(listen)
        policy_ = access_policy(host, users, tls_cert, tls_key, insecure)
        station = load_station(station_path)
        quantiles = forecast_quantiles(forecaster)
        if log is None and not demo:
            raise ConfigError(
                "give --log LOG.sqlite (the file `wetwell control run --log` writes), or --demo"
            )
        children: list[subprocess.Popen[bytes]] = []
        try:
            if demo:
                log = log or Path("demo-live") / "log.sqlite"
                _start_demo(children, station_path, log, speedup, policy, opcua_port, forecaster)
            assert log is not None
            reader = LogReader(log, station)
            app = create_app(
                reader,
                station,
                policy_,
                report_dir=report,
                poll_s=poll_s,
                window_h=window_h,
                quantiles=quantiles,
            )
            scheme = "https" if policy_.tls else "http"
            shown = f"[{host}]" if ":" in host else host
            console.print(
                f"[green]dashboard[/] of {log} on {scheme}://{shown}:{port}/ "
                f"({'login required' if policy_.login else 'no login: loopback only'}); Ctrl-C stops"
            )
            config = uvicorn.Config(
                app,
                host=host,
                port=port,
                log_level="warning",
                ssl_certfile=str(tls_cert) if tls_cert else None,
                ssl_keyfile=str(tls_key) if tls_key else None,
            )
            uvicorn.Server(config).run()
        finally:
            for child in reversed(children):
                child.terminate()
            for child in reversed(children):
                with contextlib.suppress(subprocess.TimeoutExpired):
                    child.wait(timeout=30)


def _start_demo(
    children: list[subprocess.Popen[bytes]],
    station_path: Path,
    log: Path,
    speedup: float,
    policy: str,
    port: int,
    forecaster: Path | None,
) -> None:
    """``plant serve`` and ``control run`` on loopback (appended to ``children`` as they start, so
    the caller stops them whatever happens), the log in ``log``; waits for its first step."""
    from wetwell.service.tags import default_tagmap_path

    folder = log.parent
    folder.mkdir(parents=True, exist_ok=True)
    endpoint = f"opc.tcp://127.0.0.1:{port}"
    server = subprocess.Popen(
        [*WETWELL, "plant", "serve", "--station", str(station_path), "--endpoint", endpoint,
         "--speedup", f"{speedup:g}", "--allow-anonymous", "--pki", str(folder / "pki")],
    )  # fmt: skip
    service_args = [
        *WETWELL, "control", "run", "--endpoint", endpoint, "--tags", str(default_tagmap_path()),
        "--policy", policy, "--log", str(log), "--station", str(station_path), "--speedup", f"{speedup:g}", "--quiet",
    ]  # fmt: skip
    if forecaster is not None:
        service_args += ["--forecaster", str(forecaster)]
    children.append(server)
    time.sleep(1.0)  # the server binds its port first; the service retries anyway
    children.append(subprocess.Popen(service_args))
    t_end = time.monotonic() + 60.0
    while not _has_steps(log):
        for child in children:
            if child.poll() is not None:
                what = " ".join(str(a) for a in list(child.args)[3:5])  # type: ignore[arg-type]
                raise ConfigError(
                    f"--demo: `wetwell {what}` exited with {child.returncode}; see the messages above"
                )
        if time.monotonic() > t_end:
            raise ConfigError(f"--demo: no step in {log} after 60 s; see the messages above")
        time.sleep(0.2)


def _has_steps(log: Path) -> bool:
    import sqlite3

    if not log.is_file():
        return False
    try:
        con = sqlite3.connect(f"file:{log.resolve()}?mode=ro", uri=True)
        try:
            return con.execute("SELECT 1 FROM transitions LIMIT 1").fetchone() is not None
        finally:
            con.close()
    except sqlite3.Error:
        return False
