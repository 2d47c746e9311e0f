"""CLI sub-commands of the forecast stage: ``wetwell forecast fit | evaluate``."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from wetwell.errors import WetwellError
from wetwell.forecast.conformal import DEFAULT_ADAPT_RATE

console = Console(stderr=True)


def _quantiles(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise typer.BadParameter(f"quantiles must be comma-separated numbers, got {text!r}") from None


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    forecast = typer.Typer(
        help="Probabilistic multi-step intake forecasts (quantiles per lead).", no_args_is_help=True
    )

    @forecast.command("fit")
    def fit(
        data: Path = typer.Option(
            ..., "--data", help="ingest folder with grid.parquet (and episodes.parquet)"
        ),
        out: Path = typer.Option(..., "--out", help="model folder to write"),
        horizon: int = typer.Option(20, help="lead steps H"),
        quantiles: str = typer.Option("0.05,0.1,0.25,0.5,0.75,0.9,0.95", help="nominal proportions"),
        lags: int = typer.Option(0, help="number of lags; 0 = choose by the MAE-versus-lags curve"),
        trials: int = typer.Option(8, help="Optuna trials for GBT (0 = defaults)"),
        folds: int = typer.Option(3, help="time-ordered CV folds for tuning"),
        episode_folds: int = typer.Option(3, help="time blocks for out-of-fold training-episode forecasts"),
        jobs: int = typer.Option(
            0, help="GBT leads fitted side by side, one LightGBM thread each (0 = all cores)"
        ),
        max_rows_gbt: int = typer.Option(0, help="cap on GBT training rows per lead (0 = all)"),
        seed: int = typer.Option(0),
        episodes: bool = typer.Option(True, help="write DIR/forecasts.parquet for the episodes"),
        station: Path | None = typer.Option(
            None, "--station", help="station file: its time zone (scada.timestamp.timezone) and rain: section"
        ),
        calibration_frac: float = typer.Option(
            0.2, help="latest share of the in-sample rows that calibrates gbt, lqr and auto (0 = none)"
        ),
        adapt_rate: float = typer.Option(
            DEFAULT_ADAPT_RATE,
            help="step of the tracked calibration shifts, a share of the median's MAE (0 = fixed shifts)",
        ),
        bags: int = typer.Option(
            1, help="GBT boosters averaged per quantile, each with its own seed (gbt, auto; 1 = none)"
        ),
    ) -> None:
        """Tune and fit gbt, lqr, cond_by_hour, persistence and auto; forecast every episode step."""
        from wetwell.config import load_station
        from wetwell.forecast.pipeline import fit_suite

        try:
            st = load_station(station) if station is not None else None
            with console.status("fitting forecasters…"):
                suite = fit_suite(
                    data,
                    out,
                    horizon=horizon,
                    quantiles=_quantiles(quantiles),
                    lags=lags or None,
                    trials=trials,
                    folds=folds,
                    episode_folds=episode_folds,
                    n_jobs=jobs or None,
                    max_rows_gbt=max_rows_gbt or None,
                    seed=seed,
                    episodes=episodes,
                    progress=lambda m: console.log(m),
                    timezone=st.scada.timestamp.timezone if st is not None else "UTC",
                    calibration_frac=calibration_frac,
                    adapt_rate=adapt_rate,
                    rain=st.rain if st is not None else None,
                    station_dir=station.parent if station is not None else None,
                    bags=bags,
                )
        except WetwellError as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        console.print(f"models in {out} ({suite['seconds']['total']:.0f} s); lags {suite['n_lags']}")

    @forecast.command("evaluate")
    def evaluate(
        data: Path = typer.Option(..., "--data", help="ingest folder with grid.parquet"),
        model: Path = typer.Option(..., "--model", help="model folder from `wetwell forecast fit`"),
        out: Path = typer.Option(..., "--out", help="report folder to write"),
        max_lags: int = typer.Option(16, help="longest lag count on the MAE-versus-lags curve"),
    ) -> None:
        """Score the models out of sample: forecast.json, CSV tables, PNG figures."""
        from wetwell.forecast.pipeline import evaluate_suite

        try:
            with console.status("evaluating…"):
                result = evaluate_suite(
                    data, model, out, max_lags=max_lags, progress=lambda m: console.log(m)
                )
        except WetwellError as err:
            console.print(f"[red]error:[/red] {err}")
            raise typer.Exit(2) from None
        for name, m in result["models"].items():
            crps = m["crps_m3h"]
            console.print(
                f"{name:>13}: MAE lead 1/{result['leads'][-1]} = {m['mae_m3h'][0]:.0f}/{m['mae_m3h'][-1]:.0f} m³/h"
                + (f", CRPS {crps[0]:.0f}/{crps[-1]:.0f}" if crps else "")
            )
        typer.echo(json.dumps({"report": str(out / "forecast.json")}))

    app.add_typer(forecast, name="forecast")
