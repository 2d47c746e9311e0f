"""CLI sub-commands of this stage, registered on the main Typer app by ``wetwell.cli``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.console import Console
from rich.table import Table

from wetwell.config import default_station_path, load_station
from wetwell.data.episodes import DEFAULT_SPLIT, MIN_EPISODE_S, MIN_EPISODE_STEPS, MIN_STEPS, TEST_FRAC
from wetwell.errors import WetwellError


def quality_table(quality: dict[str, Any]) -> Table:
    """The per-signal quality counts of ``quality.json`` as a rich table."""
    table = Table(title=f"Data quality — {quality['file']} ({quality['records_read']:,} records)")
    table.add_column("signal", no_wrap=True)
    table.add_column("from column [unit]", overflow="fold")
    for head in ("missing", "text", "range", "stuck", "spikes", "valid"):
        table.add_column(head, justify="right", no_wrap=True)
    for name, q in quality["signals"].items():
        counts = [q["missing"], q["unparsable"], q["out_of_range"], q["stuck"], q["spikes"]]
        cells = [f"{c:,}" if c else "·" for c in counts]
        share = q["valid"] / q["records"] if q["records"] else 0.0
        style = "red" if share < 0.9 else ("yellow" if share < 0.99 else "")
        column = q["source_column"]
        origin = "absent" if column is None else ("" if column == name else str(column))
        if q["unit"] not in ("m", "m3/h", "kW", "Hz", "0/1"):
            origin += f" [{q['unit']}]"
        table.add_row(name, origin, *cells, f"{share:.1%}", style=style)
    return table


def _print_summary(console: Console, quality: dict[str, Any]) -> None:
    console.print(quality_table(quality))
    dropped = {k: v for k, v in quality["records_dropped"].items() if v}
    lines = [
        f"records dropped: {', '.join(f'{v:,} {k}' for k, v in dropped.items()) or 'none'}; "
        f"out of time order: {quality['out_of_order']:,}",
        f"gaps > {quality['gaps']['tolerance_s']:g} s: {quality['gaps']['count']:,} "
        f"(total {quality['gaps']['total_s'] / 3600:.1f} h, longest {quality['gaps']['longest_s'] / 3600:.1f} h)",
        f"grid ({quality['grid']['step_s']:g} s): {quality['grid']['valid']:,} of {quality['grid']['steps']:,} "
        f"steps valid; {quality['grid']['valid_in_short_stretches']:,} valid steps in "
        f"{quality['grid']['short_stretches']:,} stretches too short for an episode",
        f"4-min view: {quality['view']['records_above_alarm']:,} records above {quality['view']['alarm_m']:g} m "
        f"→ {quality['view']['steps_excluded_above_alarm']:,} steps excluded",
    ]
    for name, note in {**quality["timestamp"], **quality["notes"]}.items():
        if name != "column":
            lines.append(f"[yellow]{name}[/]: {note}")
    for line in lines:
        console.print(line)
    e = quality["episodes"]
    console.print(
        f"[bold]{e['n_episodes']} episodes[/] ({e['n_train']} train / {e['n_test']} test, split {e['split']}), "
        f"{e['steps_total']:,} steps, {e['steps_min']}–{e['steps_max']} per episode"
    )
    for warning in quality.get("split_warnings", []):
        console.print(f"[yellow]split[/]: {warning}")
    for f in quality.get("pumps_out_of_service", []):
        span = "the whole export" if f["whole_export"] else f"{f['idle_s'] / 86400:.1f} days"
        mark = " (marked available: false)" if f["marked_unavailable"] else ""
        console.print(f"[yellow]pump {f['pump']}[/]: no power drawn for {span}{mark}")
    balance = quality.get("mass_balance", {})
    if balance.get("checked"):
        console.print(
            f"mass balance: inflow / (outflow + storage) {balance['inflow_vs_outflow']:.3f}, "
            f"storage change / net inflow {balance['storage_vs_net']:.3f}"
            + (f" (factor {balance['factor']:.4g} confirmed)" if balance.get("confirmed") else "")
        )
    if e["n_test"] == 0:
        console.print(
            "[yellow]no test episode[/]: with fewer than two episodes every one goes to train; "
            "out-of-sample scores need a longer history or a smaller --min-steps"
        )


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""

    @app.command("ingest")
    def ingest_command(
        scada_file: Path = typer.Argument(
            ..., help="SCADA export: Excel .xlsx or .xls, CSV (, ; tab |; UTF-8/16, decimal comma) or Parquet"
        ),
        station: Path = typer.Option(default_station_path(), "--station", help="station file (YAML)"),
        out: Path = typer.Option(..., "--out", help="output folder (grid, view, episodes, quality.json)"),
        min_steps: int | None = typer.Option(
            None,
            "--min-steps",
            help=f"shortest episode, in grid steps [default: {MIN_STEPS} at a 2-min step, the same "
            f"{MIN_EPISODE_S / 3600:.3g} h at the station's step, at least {MIN_EPISODE_STEPS}]",
        ),
        max_steps: int | None = typer.Option(
            None,
            "--max-steps",
            help="longest episode, in grid steps: longer stretches without a gap are cut into "
            "near-equal episodes, so a history with few outages can still be split [default: no cut]",
        ),
        split: str = typer.Option(
            DEFAULT_SPLIT, "--split", help="chronological (test after train) or random"
        ),
        seed: int = typer.Option(0, "--seed", help="seed of the random split"),
        test_frac: float = typer.Option(
            TEST_FRAC, "--test-frac", help="share of the steps (in whole episodes) put in test"
        ),
        force: bool = typer.Option(
            False, "--force", help="replace an output folder an earlier `wetwell ingest` wrote"
        ),
    ) -> None:
        """Read a utility's SCADA history: check it, resample it, cut it into episodes."""
        from wetwell.data.ingest import ingest

        console = Console()
        err = Console(stderr=True)
        if split not in ("chronological", "random"):
            err.print(f"[red]error:[/] --split must be 'chronological' or 'random', got {split!r}")
            raise typer.Exit(2)
        try:
            st = load_station(station)
            with console.status("ingesting") as status:
                result = ingest(
                    scada_file,
                    st,
                    out,
                    min_steps=min_steps,
                    max_steps=max_steps,
                    split=split,  # type: ignore[arg-type]
                    seed=seed,
                    test_frac=test_frac,
                    overwrite=force,
                    progress=lambda msg: status.update(f"ingest: {msg}"),
                    station_file=station,
                )
        except WetwellError as exc:
            err.print("[red]error:[/]", end=" ")
            err.print(str(exc), soft_wrap=True, markup=False, highlight=False)
            raise typer.Exit(2) from None
        _print_summary(console, result.quality)
        console.print(f"written to {result.out_dir}/ (quality.json, episodes.json, grid, view4min, episodes)")
