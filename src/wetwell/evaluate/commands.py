"""CLI: ``wetwell evaluate`` (``wetwell demo`` is in :mod:`wetwell.stage_commands`)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from wetwell.control.mpc import UNCERTAINTIES, Uncertainty
from wetwell.errors import WetwellError


def headline_table(doc: dict, side: str = "emulator") -> Table:
    from wetwell.evaluate.report import SCENARIO_LABELS, headline_rows

    table = Table(
        title=f"{doc['station']}: {doc['test_episodes']} test episodes, {doc['test_days']:.1f} days, on the {side}"
    )
    cols = (
        "scenario",
        "alarm records",
        "dry records",
        "energy MWh",
        "vs rules",
        "vs rules corrected",
        "level m",
        "starts/day",
        "takeovers/day",
        "saving captured",
        "plan CPU p99 ms",
    )
    for col in cols:
        table.add_column(col, justify="left" if col == "scenario" else "right")
    for r in headline_rows(doc["scenarios"], side):
        table.add_row(
            SCENARIO_LABELS.get(r["scenario"], r["scenario"]),
            str(r["alarm_records"]),
            str(r["dry_records"]),
            f"{r['energy_mwh']:.1f}",
            _pct(r["saving_vs_rules_pct"]),
            _pct(r["saving_vs_rules_corrected_pct"]),
            r["level"],
            f"{r['starts_per_day']:.1f}",
            "–" if r["takeovers_per_day"] is None else f"{r['takeovers_per_day']:.1f}",
            "–" if r["saving_captured"] is None else f"{r['saving_captured']:.2f}",
            "–" if r["solve_cpu_ms_p99"] is None else f"{r['solve_cpu_ms_p99']:.0f}",
        )
    return table


def money_table(doc: dict, side: str = "emulator") -> Table:
    """The report's money table of one side (``evaluation.json → money``), empty columns left out."""
    from wetwell.evaluate.report import MONEY_BRIEF, money_rows

    headers, rows = money_rows(doc["money"], side, MONEY_BRIEF, labels=False)
    table = Table(title=f"money and motors, on the {side}")
    for h in headers:
        table.add_column(h, justify="left" if h == "scenario" else "right", no_wrap=h == "scenario")
    for r in rows:
        table.add_row(*(_cell(v) for v in r))
    return table


def _cell(v: object) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:,.3g}" if abs(v) < 1000 else f"{v:,.0f}"
    return str(v)


def print_warnings(console: Console, doc: dict) -> None:
    """The report's warnings (an unfit emulator, runs outside its envelope), in red."""
    for w in doc.get("warnings", []):
        console.print(f"[bold red]warning:[/bold red] {w}")


def _uncertainty(value: str) -> Uncertainty:
    if value not in UNCERTAINTIES:
        raise typer.BadParameter(f"--mpc-uncertainty {value!r}: give one of {', '.join(UNCERTAINTIES)}")
    return value  # type: ignore[return-value]


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{v:+.1f} %"


def register(app: typer.Typer) -> None:
    @app.command("evaluate")
    def evaluate_cmd(
        data: Path = typer.Option(..., "--data", help="ingest folder (test episodes, forecasts.parquet)"),
        emulator: Path = typer.Option(..., "--emulator", help="fitted emulator folder"),
        runs: list[Path] = typer.Option(
            [], "--runs", help="run folder(s) of `wetwell train` (one per forecast variant, or their parent)"
        ),
        out: Path = typer.Option(..., "--out", help="report folder to write"),
        station: Path | None = typer.Option(
            None, "--station", help="station file of the plant's physics (default: the emulator's)"
        ),
        sweep: Path | None = typer.Option(
            None, "--sweep", help="a `wetwell sweep` folder whose alarms-energy trade-off joins the report"
        ),
        tags: Path | None = typer.Option(
            None,
            "--tags",
            help="the service's tag map whose safety limits the agents run under (default: the built-in one)",
        ),
        mpc: bool = typer.Option(
            True, "--mpc/--no-mpc", help="add model-predictive control (planning on the emulator) beside PPO"
        ),
        mpc_uncertainty: str = typer.Option(
            "upper",
            "--mpc-uncertainty",
            help="how MPC uses the probabilistic forecast: upper (plan on q75), median, scenarios",
        ),
        mpc_replan_every: int = typer.Option(
            1, "--mpc-replan-every", min=1, help="MPC plans every N steps (between plans its cost-to-go acts)"
        ),
    ) -> None:
        """Score rules, PPO, MPC and the optimum on the test episodes, on the emulator and the physics."""
        from rich.progress import Progress

        from wetwell.evaluate.evaluate import evaluate

        console = Console()
        try:
            with Progress(console=console, transient=True) as bar:
                task = bar.add_task("evaluating", total=None)
                doc = evaluate(
                    data,
                    emulator,
                    runs,
                    out,
                    station,
                    progress=lambda m: bar.update(task, description=m),
                    sweep_dir=sweep,
                    tags=tags,
                    mpc=mpc,
                    mpc_uncertainty=_uncertainty(mpc_uncertainty),
                    mpc_replan_every=mpc_replan_every,
                )
        except WetwellError as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        console.print(headline_table(doc, "emulator"))
        console.print(headline_table(doc, "plant"))
        if "money" in doc:
            console.print(money_table(doc, "emulator"))
            console.print(money_table(doc, "plant"))
        print_warnings(console, doc)
        console.print(f"report: {out / 'index.html'} and {out / 'evaluation.json'}")
