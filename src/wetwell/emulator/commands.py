"""CLI: ``wetwell emulator identify`` and ``wetwell emulator fit`` — learn the station from its data (DIGEST §4)."""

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
    env = scores.get("outside_envelope")
    if env:
        table.add_row("test steps outside the training envelope", f"{env['any']:.1%}", "-", "")
    for kind, row in (scores.get("compare") or {}).items():
        if "error" in row:
            table.add_row(f"compare {kind}: not fitted", row["error"][:60], "", "")
            continue
        rv_k = row.get("rules_vs_record") or {}
        gap = f", rules energy {rv_k['energy_gap_frac']:+.1%}" if "energy_gap_frac" in rv_k else ""
        above = row.get("outflow_nmae_above_train_max")
        leaf = " — its booster collapsed to one leaf" if row.get("outflow_booster_one_leaf") else ""
        table.add_row(
            f"compare {kind}: NMAE (above training max){gap}{leaf}",
            f"{row['outflow_nmae']:.4f}" + (f" ({above:.4f})" if above is not None else ""),
            "-",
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


def print_fitness(scores: dict[str, Any], console: Console) -> bool:
    """Print the fitness verdict; a loud panel when the emulator is not fit to train on. Returns ``fit``."""
    from rich.panel import Panel

    from wetwell.emulator.checks import unfit_message

    fit = scores.get("fitness")
    if fit is None:
        return True
    if fit["fit"]:
        console.print("[green]fitness checks passed[/] (emulator.json → fitness)")
        return True
    console.print(
        Panel(
            f"THIS EMULATOR IS NOT FIT TO TRAIN ON: {unfit_message(fit)}.\n"
            "A policy trained on it learns the emulator's errors; `wetwell train` refuses it "
            "unless given --accept-unfit.",
            title="WARNING",
            border_style="bold red",
            style="bold red",
        )
    )
    return False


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
        kind: str = typer.Option(
            "physics+gbt",
            "--kind",
            help="physics+gbt (identified physics + GBT residual) or gbt (the paper's)",
        ),
        compare: bool = typer.Option(False, "--compare", help="also fit the other kind and score it beside"),
        train_max_flow: float | None = typer.Option(
            None,
            "--train-max-flow",
            help="leave training steps whose intake or outflow is higher out [m³/h] (cut storms)",
        ),
    ) -> None:
        """Fit the outflow model, the level regression and the power model on the training episodes; score; save."""
        from wetwell.emulator.fit import FIGURE, fit_emulator

        console = Console()
        err = Console(stderr=True)
        if kind not in ("physics+gbt", "gbt"):
            err.print(f"[red]error:[/] --kind must be 'physics+gbt' or 'gbt', got {kind!r}")
            raise typer.Exit(2)
        try:
            st = load_station(station)
            with console.status("fitting the emulator") as status:
                result = fit_emulator(
                    data,
                    st,
                    out,
                    kind=kind,
                    compare=compare,
                    checks=checks,
                    drift=drift,
                    train_max_flow_m3h=train_max_flow,
                    progress=lambda m: status.update(f"emulator: {m}"),
                )
        except WetwellError as exc:
            err.print("[red]error:[/]", end=" ")
            err.print(str(exc), soft_wrap=True, markup=False, highlight=False)
            raise typer.Exit(2) from None
        console.print(scores_table(result.scores))
        extra = ", identified.yaml, identify_residuals.png" if result.emulator.identified is not None else ""
        console.print(
            f"written to {result.model_dir}/ (outflow.lgb.txt, model.json, station.json, emulator.json, {FIGURE}{extra})"
        )
        print_fitness(result.scores, console)

    @emulator_app.command("identify")
    def identify_command(
        data: Path = typer.Option(..., "--data", help="ingest output folder (episodes)"),
        out: Path = typer.Option(..., "--out", help="folder for identified.yaml and identify_residuals.png"),
        station: Path = typer.Option(default_station_path(), "--station", help="station file (YAML)"),
        by: str = typer.Option("size", "--by", help="one curve per pump size (size) or per pump (pump)"),
    ) -> None:
        """Identify pump curves, efficiencies and the rising main from the training episodes; write a station-file section."""
        from wetwell.data.episodes import load_episodes
        from wetwell.emulator.identify import RESIDUALS_PNG, identify, plot_residuals, write_identified

        console = Console()
        err = Console(stderr=True)
        if by not in ("size", "pump"):
            err.print(f"[red]error:[/] --by must be 'size' or 'pump', got {by!r}")
            raise typer.Exit(2)
        try:
            st = load_station(station)
            episodes = load_episodes(data, st)
            train = episodes.loc[episodes["split"] == "train"]
            source = str(Path(data) / "episodes.parquet")
            ident = identify(train, st, by=by, source=source)  # type: ignore[arg-type]
            path = write_identified(ident, st, out, source)
            plot_residuals(ident, st, train, Path(out) / RESIDUALS_PNG)
        except WetwellError as exc:
            err.print("[red]error:[/]", end=" ")
            err.print(str(exc), soft_wrap=True, markup=False, highlight=False)
            raise typer.Exit(2) from None
        console.print(path.read_text(), markup=False, highlight=False)
        console.print(
            f"outflow MAE of the identified physics {ident.outflow_mae_m3h:.0f} m³/h on {ident.steady_steps} steady steps; "
            f"written {path} and {Path(out) / RESIDUALS_PNG}"
        )
