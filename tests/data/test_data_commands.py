"""The ``wetwell ingest`` command: a table and files on success, one clear message on failure."""

from __future__ import annotations

import json

import typer
from typer.testing import CliRunner

from wetwell.config import default_station_path
from wetwell.data.commands import register


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def _root() -> None:  # keeps ``ingest`` a sub-command, as in the full CLI
        pass

    register(app)
    return app


def test_ingest_command_writes_and_reports(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 400), tmp_path / "scada.csv")
    out = tmp_path / "out"
    args = ["ingest", str(src), "--station", str(default_station_path()), "--out", str(out)]
    result = CliRunner().invoke(_app(), [*args, "--min-steps", "50", "--split", "random", "--seed", "7"])
    assert result.exit_code == 0, result.output
    assert "Data quality" in result.output and "1 episodes" in result.output
    summary = json.loads((out / "episodes.json").read_text())
    assert (summary["split"], summary["seed"], summary["min_steps"]) == ("random", 7, 50)


def test_ingest_command_prints_the_error_without_a_traceback(station, tmp_path, regular_records, write_csv):
    src = write_csv(regular_records(station, 40).drop(columns="inflow_m3h"), tmp_path / "scada.csv")
    result = CliRunner().invoke(_app(), ["ingest", str(src), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert "required signal inflow_m3h not found" in result.output
    assert "Traceback" not in result.output and not (tmp_path / "out").exists()
