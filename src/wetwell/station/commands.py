"""CLI: ``wetwell simulate`` — a simulated SCADA history of the virtual station."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from wetwell.config import default_station_path, load_station

console = Console()

_UNITS = {
    "level_mean_m": "m",
    "level_std_m": "m",
    "alarm_fraction": "-",
    "overflow_records": "records",
    "overflow_m3": "m³",
    "energy_kwh": "kWh",
    "kwh_per_m3": "kWh/m³",
    "share_2min": "-",
    "share_3min": "-",
    "share_over_5min": "-",
    "inflow_mean_m3h": "m³/h",
    "records": "records",
    "pump_starts_per_day": "1/day",
}


def summary_table(summary: dict[str, float], title: str) -> Table:
    table = Table(title=title)
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_column("unit")
    for key, value in summary.items():
        shown = f"{value:,.4g}" if isinstance(value, float) else f"{value:,}"
        table.add_row(key, shown, _UNITS.get(key, ""))
    return table


def register(app: typer.Typer) -> None:
    @app.command()
    def simulate(
        station: Path = typer.Option(default_station_path(), help="station file [YAML]"),
        days: float = typer.Option(365.0, min=0.01, help="simulated time [days]"),
        seed: int = typer.Option(0, help="seed of every random draw (intake, maintenance, historian)"),
        out: Path = typer.Option(
            Path("history.parquet"),
            help="SCADA record to write (.parquet, .csv; .xlsx = the utility's export per the scada map)",
        ),
        start: str = typer.Option("2024-01-01", help="first timestamp (UTC)"),
        intake: Path | None = typer.Option(
            None, help="measured intake [m³/h] (CSV/Parquet, timestamp + inflow_m3h) instead of the generator"
        ),
    ) -> None:
        """Run the virtual station under today's rule control and write its SCADA history."""
        from wetwell.station.intake import read_intake
        from wetwell.station.simulate import check_output_format, simulate_history, write_history

        check_output_format(out)
        st = load_station(station)
        series = read_intake(intake) if intake is not None else None
        result = simulate_history(st, days, seed=seed, start=start, inflow_m3h=series, show_progress=True)
        path, summary_path = write_history(result, out, st)
        console.print(summary_table(result.summary, f"{st.name}: {days:g} days under today's rules"))
        console.print(f"wrote {path} ({len(result.history):,} records) and {summary_path}")
