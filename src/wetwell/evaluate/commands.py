"""CLI: ``wetwell evaluate`` and ``wetwell demo``."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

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
        )
    return table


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
    ) -> None:
        """Score rules, PPO and the optimum on the test episodes, on the emulator and the physics."""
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
                )
        except WetwellError as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        console.print(headline_table(doc, "emulator"))
        console.print(headline_table(doc, "plant"))
        console.print(f"report: {out / 'index.html'} and {out / 'evaluation.json'}")

    @app.command("demo")
    def demo_cmd(
        out: Path = typer.Option(
            Path("demo-out"), "--out", help="output folder (laid out like the stages' own commands)"
        ),
        station: Path | None = typer.Option(
            None, "--station", help="station file (default: the built-in station)"
        ),
        days: float | None = typer.Option(
            None, "--days", help="simulated history [days] (default 150; --full 365)"
        ),
        budget: float = typer.Option(
            1.0, "--budget", min=0.01, help="scales the training steps of each agent"
        ),
        seed: int = typer.Option(0, "--seed", help="fixes every random draw of the chain"),
        full: bool = typer.Option(
            False,
            "--full",
            help="the paper's configuration as written, for comparison: Appendix B (15k iterations per agent, "
            "c2 = 0.4, no start price), a year of history; it does not reproduce the paper's result here "
            "(docs/ppo.md)",
        ),
    ) -> None:
        """Run the whole chain on the built-in station: simulate → ingest → forecast → emulate → train → evaluate."""
        from wetwell.pipeline import run_demo

        console = Console()
        try:
            doc = run_demo(out, station, days=days, budget=budget, seed=seed, full=full, console=console)
        except WetwellError as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        console.print(headline_table(doc, "emulator"))
        console.print(headline_table(doc, "plant"))
        console.print(f"report: {out / 'report' / 'index.html'}")
