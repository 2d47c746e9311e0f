"""The virtual station's rain gauge and rain forecast (station/intake.py, station/simulate.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from wetwell.config import load_station
from wetwell.station.intake import RainGauge, generate_intake
from wetwell.station.simulate import simulate_history, write_history

STATION = Path(__file__).resolve().parents[2] / "stations" / "default.yaml"


def test_gauge_leaves_the_intake_unchanged_and_follows_the_storms() -> None:
    model = load_station(STATION).virtual.intake
    t0 = pd.Timestamp("2024-01-01", tz="UTC")
    dry = generate_intake(model, t0, 60 * 96, 900.0, np.random.default_rng(3))
    wet = generate_intake(model, t0, 60 * 96, 900.0, np.random.default_rng(3), gauge=RainGauge())
    np.testing.assert_array_equal(dry["inflow_m3h"], wet["inflow_m3h"])
    r, fc = wet["rain_mm_h"].to_numpy(), wet["rain_fc_mm_h"].to_numpy()
    assert (r >= 0).all() and (fc >= 0).all()
    # Storm runoff rises after rain: runoff in the 6 h after a rainy step beats that after a dry one.
    storm = wet["storm_m3h"].to_numpy()
    after = np.array([storm[i + 1 : i + 25].mean() for i in range(len(r) - 25)])
    rainy = r[: len(after)] > 1.0
    assert rainy.any() and after[rainy].mean() > 3 * after[~rainy].mean()
    # Drizzle (no runoff) shows on about drizzle_share of dry steps.
    no_storm = generate_intake(
        model.model_copy(update={"storms_per_day_winter": 0.0, "storms_per_day_summer": 0.0}),
        t0,
        96 * 30,
        900.0,
        np.random.default_rng(4),
        gauge=RainGauge(drizzle_share=0.05),
    )
    share = float((no_storm["rain_mm_h"] > 0).mean())
    assert 0.03 < share < 0.07 and not no_storm["rain_fc_mm_h"].any()


def test_forecast_misses_storms_at_its_rate() -> None:
    model = load_station(STATION).virtual.intake
    t0 = pd.Timestamp("2024-01-01", tz="UTC")
    g = RainGauge(
        fc_miss=0.5, fc_timing_h=0.0, fc_amount_sd=1e-6, storm_sd=1e-6, step_sd=1e-6, drizzle_share=0
    )
    f = generate_intake(model, t0, 365 * 24, 3600.0, np.random.default_rng(8), gauge=g)
    depth_true, depth_fc = f["rain_mm_h"].sum(), f["rain_fc_mm_h"].sum()
    assert 0.35 < depth_fc / depth_true < 0.65


def test_history_writes_the_rain_file(tmp_path: Path) -> None:
    st = load_station(STATION)
    plain = simulate_history(st, 1.0, seed=2)
    res = simulate_history(st, 1.0, seed=2, gauge=RainGauge())
    pd.testing.assert_frame_equal(plain.history, res.history)  # the record of a seed does not move
    assert res.rain is not None and len(res.rain) == len(res.trajectory)
    path, _ = write_history(res, tmp_path / "history.parquet")
    rain = pd.read_parquet(tmp_path / "history.rain.parquet")
    assert list(rain.columns) == ["timestamp", "rain_mm_h", "rain_fc_mm_h"]
    assert path.is_file()
