"""The ``wetwell`` command line: one Typer app, each stage registers its sub-commands."""

from __future__ import annotations

import sys

import typer

from wetwell import stage_commands, tariff_commands
from wetwell.dashboard import commands as dashboard_commands
from wetwell.data import commands as data_commands
from wetwell.emulator import commands as emulator_commands
from wetwell.errors import WetwellError
from wetwell.evaluate import commands as evaluate_commands
from wetwell.forecast import commands as forecast_commands
from wetwell.service import commands as service_commands
from wetwell.station import commands as station_commands
from wetwell.sweep import commands as sweep_commands

app = typer.Typer(
    name="wetwell",
    help="Cut the electricity a wastewater pumping station uses without letting the tank overflow.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)

for _module in (
    station_commands,
    data_commands,
    forecast_commands,
    emulator_commands,
    stage_commands,
    service_commands,
    evaluate_commands,
    sweep_commands,
    dashboard_commands,
    tariff_commands,
):
    _module.register(app)


def main() -> None:
    """Entry point that prints project errors as one clear message, without a traceback."""
    try:
        app()
    except WetwellError as err:
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
