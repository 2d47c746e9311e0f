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
            "--no-checks",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "outflow NMAE" in res.output and "fitness checks passed" in res.output
    scores = json.loads((out / "emulator.json").read_text())
    assert scores["outflow_nmae"] == fitted.fit.scores["outflow_nmae"]  # deterministic fit
    assert "open_loop_drift" not in scores and "rules_vs_record" not in scores
    files = ("outflow.lgb.txt", "model.json", "station.json", "outflow_vs_power.png", "identified.yaml")
    for name in files:
        assert (out / name).is_file()


def test_identify_command_prints_and_writes_the_station_section(fitted, tmp_path):
    station_file = tmp_path / "station.yaml"
    station_file.write_text(json.dumps(fitted.station.model_dump(mode="json")))
    res = CliRunner().invoke(
        app,
        [
            "emulator",
            "identify",
            "--data",
            str(fitted.data_dir),
            "--out",
            str(tmp_path / "id"),
            "--station",
            str(station_file),
        ],
    )
    assert res.exit_code == 0, res.output
    assert "rising_main:" in res.output and "shutoff_head_m" in res.output
    assert (tmp_path / "id" / "identified.yaml").is_file() and (
        tmp_path / "id" / "identify_residuals.png"
    ).is_file()


def test_fit_command_reports_a_missing_ingest_folder(tmp_path):
    res = CliRunner().invoke(
        app, ["emulator", "fit", "--data", str(tmp_path / "nope"), "--out", str(tmp_path / "m")]
    )
    assert res.exit_code == 2
    assert "wetwell ingest" in res.output
