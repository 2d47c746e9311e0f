"""Features: hand-computed values, no look-ahead, any grid step."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wetwell.errors import ConfigError, DataError
from wetwell.forecast import features as ft


def _series(n: int, step_s: float, seed: int = 0) -> pd.Series:
    rng = np.random.default_rng(seed)
    idx = pd.date_range("2024-03-01", periods=n, freq=pd.Timedelta(seconds=step_s), tz="UTC")
    return pd.Series(5000 + rng.normal(0, 300, n).cumsum() * 0.1 + rng.normal(0, 50, n), index=idx)


def test_values_match_hand_formulas() -> None:
    s = _series(2000, 120.0)
    w = s.to_numpy()
    names = ft.all_features(8)
    i, k = 1500, 3
    x = ft.feature_block(w, int(s.index[0].value), 120.0, np.array([i]), [k], names)[0, 0]
    row = dict(zip(names, x, strict=True))
    for j in range(1, 9):
        assert row[f"lag{j}"] == w[i - j + 1]
    assert row["day_lag"] == w[i + k - 720]  # 24 h of 2-min steps before the target
    assert row["cot"] == pytest.approx((w[i] - w[i - 1]) / (120.0 / 3600.0))
    assert row["god"] == pytest.approx((w[i - 1] - w[i]) / w[i])
    target = s.index[i + k]
    assert row["hour"] == pytest.approx(target.hour + target.minute / 60)
    assert row["weekday"] == target.day_of_week
    assert row["month"] == target.month
    assert ft.targets(w, np.array([i]), k)[0] == w[i + k]


@pytest.mark.parametrize("step_s", [120.0, 900.0])
def test_no_feature_reads_after_issue_time(step_s: float) -> None:
    """Perturb every value after t: every feature at t, at every lead, is unchanged."""
    s = _series(3 * ft.steps_per_day(step_s), step_s, seed=1)
    w = s.to_numpy()
    names = ft.all_features(8)
    horizon = 20
    t = np.arange(ft.steps_per_day(step_s) + 10, len(w) - horizon, 37)
    leads = list(range(1, horizon + 1))
    rng = np.random.default_rng(2)
    for i in t[:25]:
        w2 = w.copy()
        w2[i + 1 :] = rng.normal(0, 1e6, w2.size - i - 1)
        a = ft.feature_block(w, 0, step_s, np.array([i]), leads, names)
        b = ft.feature_block(w2, 0, step_s, np.array([i]), leads, names)
        np.testing.assert_array_equal(a, b)
        # and the features at t do depend on the value at t (the test can fail)
        w3 = w.copy()
        w3[i] += 1.0
        assert not np.array_equal(a, ft.feature_block(w3, 0, step_s, np.array([i]), leads, names))


def test_step_inferred_and_day_lag_follows_it() -> None:
    s = _series(500, 900.0)
    series, step_s = ft.uniform_series(s)
    assert step_s == 900.0
    assert ft.steps_per_day(step_s) == 96
    w = series.to_numpy()
    x = ft.feature_block(w, 0, step_s, np.array([200]), [1], ("day_lag",))
    assert x[0, 0, 0] == w[200 + 1 - 96]


def test_missing_rows_become_nan_and_irregular_grid_is_an_error() -> None:
    s = _series(100, 120.0)
    holed = s.drop(s.index[40:45])
    series, step_s = ft.uniform_series(holed)
    assert step_s == 120.0 and len(series) == 100 and series.isna().sum() == 5
    x = ft.feature_block(series.to_numpy(), 0, step_s, np.array([46]), [1], ft.lag_names(3))
    assert np.isnan(x[0, 0, 2]) and np.isfinite(x[0, 0, 0])  # lag3 reads row 44 (missing)
    bad = s.copy()
    bad.index = bad.index.insert(0, bad.index[0] - pd.Timedelta(seconds=50))[:-1]
    with pytest.raises(DataError, match="multiples"):
        ft.uniform_series(bad)


def test_horizon_beyond_a_day_is_refused() -> None:
    with pytest.raises(ConfigError, match="24 h"):
        ft.check_horizon(900.0, 97)
    ft.check_horizon(900.0, 96)


def test_impute_uses_only_issue_time_values() -> None:
    names = ("lag1", "lag2", "lag3", "day_lag", "cot", "god")
    x = np.array([[10.0, np.nan, np.nan, np.nan, np.nan, 0.5], [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]])
    filled, n = ft.impute_backward(x, names)
    np.testing.assert_array_equal(filled[0], [10.0, 10.0, 10.0, 10.0, 0.0, 0.5])
    np.testing.assert_array_equal(filled[1], x[1])
    assert n == 1


def test_ablation_sets_follow_the_paper() -> None:
    sets = ft.ablation_sets(8)
    assert sets["M1"] == ("hour",) and sets["M2"] == ("day_lag",)
    assert set(sets["M10"]) == set(ft.all_features(8))
    assert set(sets["M8"]) - set(sets["M7"]) == {"cot"} and set(sets["M9"]) - set(sets["M7"]) == {"god"}
    assert list(sets) == list(ft.PAPER_ABLATION_M3H)
