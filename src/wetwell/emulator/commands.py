"""CLI: ``wetwell emulator fit`` — learn the station from its data (DIGEST §4)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from wetwell.config import default_station_path, load_station
from wetwell.errors import WetwellError

_ROWS = (
    ("outflow_mae_m3h", "outflow MAE", "m³/h", "350"),
    ("outflow_rmse_m3h", "outflow RMSE", "m³/h", "478"),
    ("outflow_nmae", "outflow NMAE (MAE / max intake)", "-", "0.0243"),
    ("level_mae_cm", "level MAE, one step", "cm", "4.32"),
    ("level_rmse_cm", "level RMSE, one step", "cm", "6.74"),
)


def scores_table(scores: dict[str, Any]) -> Table:
    """The out-of-sample scores beside the paper's (DIGEST §4), then the closed-loop checks."""
    table = Table(title=f"emulator of {scores['station']!r}, held out from {scores['held_out_from']}")
    for col, justify in (("figure", "left"), ("value", "right"), ("unit", "left"), ("paper", "right")):
        table.add_column(col, justify=justify)  # type: ignore[arg-type]
    for key, label, unit, paper in _ROWS:
        table.add_row(label, f"{scores[key]:.4g}", unit, paper)
    mono = scores["monotonicity_violations"]
    table.add_row(
        "monotonicity violations", f"{mono['power'] + mono['level']} / {mono['points']:,}", "points", ""
    )
    rv = scores.get("rules_vs_record")
    if rv:
        rec, emu = rv["record"], rv["emulator"]
        table.add_row(
            "rules: energy emulator / record",
            f"{emu['energy_kwh'] / 1e3:,.1f} / {rec['energy_kwh'] / 1e3:,.1f}",
            "MWh",
            "",
        )
        table.add_row(
            "rules: level emulator / record",
            f"{emu['level_mean_m']:.2f}±{emu['level_std_m']:.2f} / {rec['level_mean_m']:.2f}±{rec['level_std_m']:.2f}",
            "m",
            "",
        )
        table.add_row(
            "rules: alarm records emulator / record",
            f"{emu['alarm_records']} / {rec['alarm_records']}",
            "steps",
            "",
        )
    drift = scores.get("open_loop_drift")
    if drift:
        for key, value in drift.items():
            if key.startswith("level_rms_m_at_"):
                table.add_row(
                    f"open-loop drift after {key.rsplit('_', 1)[1]} steps", f"{value:.3f}", "m RMS", ""
                )
    return table


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
    emulator_app = typer.Typer(
        help="The station learned from its data, and its environment.", no_args_is_help=True
    )
    app.add_typer(emulator_app, name="emulator")

    @emulator_app.command("fit")
    def fit_command(
        data: Path = typer.Option(..., "--data", help="ingest output folder (view4min, episodes)"),
        out: Path = typer.Option(..., "--out", help="model folder to write (MODEL_DIR)"),
        station: Path = typer.Option(default_station_path(), "--station", help="station file (YAML)"),
        checks: bool = typer.Option(
            True, "--checks/--no-checks", help="rule control vs record, open-loop drift"
        ),
        drift: bool = typer.Option(
            True, "--drift/--no-drift", help="open-loop drift against the virtual station"
        ),
    ) -> None:
        """Fit the outflow GBT, the level regression and the frequency→power model; score; save."""
        from wetwell.emulator.fit import FIGURE, fit_emulator

        console = Console()
        err = Console(stderr=True)
        try:
            st = load_station(station)
            with console.status("fitting the emulator") as status:
                result = fit_emulator(
                    data,
                    st,
                    out,
                    checks=checks,
                    drift=drift,
                    progress=lambda m: status.update(f"emulator: {m}"),
                )
        except WetwellError as exc:
            err.print("[red]error:[/]", end=" ")
            err.print(str(exc), soft_wrap=True, markup=False, highlight=False)
            raise typer.Exit(2) from None
        console.print(scores_table(result.scores))
        console.print(
            f"written to {result.model_dir}/ (outflow.lgb.txt, model.json, station.json, emulator.json, {FIGURE})"
        )
