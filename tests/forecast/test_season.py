"""Calibration per season, by hand; a fit leaves the process's BLAS threads as it found them."""

from __future__ import annotations

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_info

from tests.forecast.conftest import intake
from wetwell.forecast.forecaster import Forecaster
from wetwell.forecast.report import MIN_SEASON_PAIRS, calibration_by_season, season_of


def test_season_of_reads_the_station_clock() -> None:
    # 2024-02-29 23:30 UTC is already 1 March on a UTC+1 clock (Berlin, winter time)
    t = pd.DatetimeIndex(["2024-02-29 23:30", "2024-06-15 12:00", "2024-11-30 23:30"], tz="UTC")
    ns = t.as_unit("ns").asi8
    assert season_of(ns, "UTC").tolist() == ["DJF", "JJA", "SON"]
    assert season_of(ns, "Europe/Berlin").tolist() == ["MAM", "JJA", "DJF"]


def test_worst_calibration_per_season_by_hand() -> None:
    taus = (0.1, 0.5, 0.9)
    n = 1000
    season = np.array(["DJF"] * 500 + ["JJA"] * 500)
    y = np.zeros((n, 2))
    # around y = 0: q0.1 = -1 (share below 0, 10 points off), q0.9 = +1 (share 1, 10 off);
    # q0.5 = +0.5 on the rows counted below it, -0.5 elsewhere
    q = np.empty((n, 2, 3))
    q[:, :, 0], q[:, :, 2] = -1.0, 1.0
    q[:, :, 1] = -0.5
    q[:250, :, 1] = 0.5  # DJF: 250 of 500 below → 0 points off
    q[500:800, 0, 1] = 0.5  # JJA lead 1: 300 of 500 → 10 points off
    q[500:, 1, 1] = 0.5  # JJA lead 2: every row → 50 points off
    got = calibration_by_season(y, q, np.ones((n, 2), dtype=bool), season, taus)
    assert set(got) == {"DJF", "JJA"}  # seasons without rows are left out
    np.testing.assert_allclose(got["DJF"]["worst_calibration_points_per_lead"], [10.0, 10.0])
    np.testing.assert_allclose(got["JJA"]["worst_calibration_points_per_lead"], [10.0, 50.0])
    assert got["JJA"]["issue_rows"] == 500
    # a season with fewer scored (row, lead) pairs than the threshold is left out
    few = np.zeros((n, 2), dtype=bool)
    few[: MIN_SEASON_PAIRS // 2 - 1] = True
    assert calibration_by_season(y, q, few, season, taus) == {}


def test_fit_restores_the_blas_threads() -> None:
    before = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    s = intake(4, seed=1)
    Forecaster("lqr", horizon=2, quantiles=(0.1, 0.5, 0.9), n_lags=3).fit(s)
    after = [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]
    assert after == before
