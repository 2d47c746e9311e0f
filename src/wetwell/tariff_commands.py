"""CLI: ``wetwell prices`` — a seeded day-ahead price series for a station's ``tariff.series``."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

console = Console()


def register(app: typer.Typer) -> None:
    @app.command()
    def prices(
        out: Path = typer.Option(Path("prices.csv"), help="price file to write (.csv or .parquet)"),
        start: str = typer.Option("2024-01-01", help="first local day"),
        days: int = typer.Option(365, min=1, help="local days to generate"),
        step_s: float = typer.Option(900.0, help="price step [s]: 900 (15-min market time units) or 3600"),
        timezone: str = typer.Option("Europe/Madrid", help="local time of the market's daily shape"),
        seed: int = typer.Option(0, help="seed of every random draw"),
    ) -> None:
        """Write a day-ahead price series with the daily and weekly shape of a European market."""
        import numpy as np

        from wetwell.errors import ConfigError
        from wetwell.tariff import day_ahead_prices, write_price_series

        try:
            frame = day_ahead_prices(start, days, step_s, np.random.default_rng(seed), timezone=timezone)
        except ValueError as err:
            raise ConfigError(f"wetwell prices: {err}") from None
        path = write_price_series(frame, out)
        p = frame["price_eur_per_mwh"]
        console.print(
            f"wrote {path}: {len(frame):,} prices from {frame['timestamp'].iloc[0]} (UTC), mean {p.mean():.1f} "
            f"EUR/MWh, range {p.min():.1f}–{p.max():.1f}; in the station file: "
            f"tariff: {{timezone: {timezone}, series: {{file: {path.name}, column: price_eur_per_mwh, unit: per_mwh}}}}"
        )
