"""CLI sub-commands of this stage, registered on the main Typer app by ``wetwell.cli``."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add this stage's commands to ``app``."""
