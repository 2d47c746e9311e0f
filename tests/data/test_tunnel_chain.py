"""The tunnel station (stations/tunnel.yaml) through every stage, with README's commands.

``simulate`` writes its history as the utility's Excel export; ``ingest``, ``forecast fit``,
``emulator fit``, ``train`` and ``evaluate`` then run as the README's "On your own SCADA
export" lists them, with their default options except the budget (12 days of history, no
tuning trials, two PPO iterations), so the chain runs in about a minute of CPU. Twelve days
show too little of the station for the emulator's fitness check: ``train`` refuses until
``--accept-unfit`` is given, as the README says.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.config import default_station_path

TUNNEL = str(default_station_path().parent / "tunnel.yaml")


@pytest.mark.slow
def test_tunnel_station_end_to_end(tmp_path: Path) -> None:
    steps = [
        ["simulate", "--station", TUNNEL, "--days", "12", "--seed", "0", "--out", "tunnel.xlsx"],
        ["ingest", "tunnel.xlsx", "--station", TUNNEL, "--out", "data/"],
        ["forecast", "fit", "--data", "data/", "--out", "forecast/", "--trials", "0"],
        ["emulator", "fit", "--data", "data/", "--station", TUNNEL, "--out", "emulator/"],
        [
            "train",
            "--data",
            "data/",
            "--emulator",
            "emulator/",
            "--forecasts",
            "all",
            "--out",
            "runs/",
            "--iterations",
            "2",
            "--no-progress",
            "--accept-unfit",
        ],
        ["evaluate", "--data", "data/", "--emulator", "emulator/", "--runs", "runs/", "--out", "report/"],
    ]
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        for args in steps:
            if "--accept-unfit" in args:
                # 12 days show too little of the station: train refuses, naming why and the fix
                refused = CliRunner().invoke(app, [a for a in args if a != "--accept-unfit"])
                assert refused.exit_code == 2
                assert "not fit to train on" in refused.output and "--accept-unfit" in refused.output
                assert not (tmp_path / "runs").exists()
            result = CliRunner().invoke(app, args)
            assert result.exit_code == 0, f"{' '.join(args)}:\n{result.output}"
    finally:
        os.chdir(cwd)
    quality = json.loads((tmp_path / "data" / "quality.json").read_text())
    assert quality["format"] == "xlsx" and quality["header_rows"]["count"] == 1
    assert quality["signals"]["inflow_m3h"]["unit"] == "m3/15 min"
    episodes = json.loads((tmp_path / "data" / "episodes.json").read_text())
    assert episodes["n_test"] >= 1 and episodes["step_s"] == 900
    report = json.loads((tmp_path / "report" / "evaluation.json").read_text())
    text = json.dumps(report)
    assert "tunnel" in text
    assert (tmp_path / "report" / "index.html").is_file()
