"""`wetwell emulator fit` end to end on an ingest folder, and its error path."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from wetwell.cli import app


def test_fit_command_writes_the_model_folder(fitted, tmp_path):
    station_file = tmp_path / "station.yaml"
    station_file.write_text(json.dumps(fitted.station.model_dump(mode="json")))  # JSON is YAML
    out = tmp_path / "model"
    res = CliRunner().invoke(
        app,
        [
            "emulator",
            "fit",
            "--data",
            str(fitted.data_dir),
            "--out",
            str(out),
            "--station",
            str(station_file),
            "--no-drift",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "outflow NMAE" in res.output and "rules: energy" in res.output
    scores = json.loads((out / "emulator.json").read_text())
    assert scores["outflow_nmae"] == fitted.fit.scores["outflow_nmae"]  # deterministic fit
    assert "open_loop_drift" not in scores
    for name in ("outflow.lgb.txt", "model.json", "station.json", "outflow_vs_power.png"):
        assert (out / name).is_file()


def test_fit_command_reports_a_missing_ingest_folder(tmp_path):
    res = CliRunner().invoke(
        app, ["emulator", "fit", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "m")]
    )
    assert res.exit_code == 2
    assert "wetwell ingest" in res.output
