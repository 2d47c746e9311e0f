"""The simulated SCADA history: recorder statistics, the year's figures, the CLI."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.station.scada import sample_times_s, sampling_shares
from wetwell.station.simulate import simulate_history


def test_sampling_intervals_follow_the_configured_shares(station):
    rng = np.random.default_rng(0)
    t = sample_times_s(60 * 86400.0, station.virtual.recorder, rng)
    shares = sampling_shares(pd.Series(pd.Timestamp("2024-01-01", tz="UTC") + pd.to_timedelta(t, unit="s")))
    assert shares["share_2min"] == pytest.approx(0.689, abs=0.02)
    assert shares["share_3min"] == pytest.approx(0.161, abs=0.02)
    assert shares["share_over_5min"] == pytest.approx(0.085, abs=0.02)


@pytest.fixture(scope="module")
def year(station):
    return simulate_history(station, 365, seed=0)


@pytest.mark.slow
def test_a_simulated_year_behaves_like_the_papers_station(year):
    s = year.summary
    assert s["level_mean_m"] == pytest.approx(6.05, abs=0.10)
    assert 0.3 <= s["level_std_m"] <= 0.5
    assert 0.01 <= s["alarm_fraction"] <= 0.04
    assert s["overflow_records"] <= 0.0005 * s["records"], "overflow only in the rarest storms"
    assert 0.018 <= s["kwh_per_m3"] <= 0.028
    assert s["share_2min"] == pytest.approx(0.689, abs=0.02)
    assert s["share_3min"] == pytest.approx(0.161, abs=0.02)
    assert s["share_over_5min"] == pytest.approx(0.085, abs=0.02)


@pytest.mark.slow
def test_the_year_has_wet_winters_and_maintenance(station, year):
    monthly = year.trajectory["inflow_m3h"].resample("MS").mean()
    winter = monthly[monthly.index.month.isin([12, 1, 2])].mean()
    summer = monthly[monthly.index.month.isin([6, 7, 8])].mean()
    assert 8500 <= winter <= 11500 and summer < 0.8 * winter
    h = year.history
    offline = sum(int((h[f"pump{i + 1}_online"] == 0).sum()) for i in range(station.n_pumps))
    assert offline > 0
    # the recorded intake is the full intake, bypass or not
    assert h["inflow_m3h"].max() > 15000


def test_cli_same_seed_same_file(tmp_path):
    runner = CliRunner()
    outs = []
    for name in ("a", "b"):
        out = tmp_path / f"{name}.csv"
        res = runner.invoke(app, ["simulate", "--days", "2", "--seed", "5", "--out", str(out)])
        assert res.exit_code == 0, res.output
        outs.append(out)
    assert outs[0].read_bytes() == outs[1].read_bytes()
    summary = json.loads((tmp_path / "a.summary.json").read_text())
    assert set(summary) >= {
        "level_mean_m",
        "level_std_m",
        "alarm_fraction",
        "overflow_records",
        "energy_kwh",
        "kwh_per_m3",
        "share_2min",
        "share_3min",
        "share_over_5min",
        "inflow_mean_m3h",
    }
    frame = pd.read_csv(outs[0])
    assert list(frame.columns[:4]) == ["timestamp", "level_m", "inflow_m3h", "outflow_m3h"]
    assert "pump5_online" in frame.columns


def test_cli_parquet_and_bad_extension(tmp_path):
    runner = CliRunner()
    res = runner.invoke(app, ["simulate", "--days", "1", "--out", str(tmp_path / "h.parquet")])
    assert res.exit_code == 0, res.output
    frame = pd.read_parquet(tmp_path / "h.parquet")
    assert str(frame["timestamp"].dt.tz) == "UTC"
    res = runner.invoke(app, ["simulate", "--days", "1", "--out", str(tmp_path / "h.xls")])
    assert res.exit_code != 0
    assert not (tmp_path / "h.xls").exists() and not (tmp_path / "h.xls.tmp").exists()
