"""On held-out virtual-station intake the models rank as the paper found (small sizes).

The full-size version (a year, H = 20, 7 quantiles, tuned) is benchmarks/bench_forecast.py.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wetwell.forecast.episodes import training_rows
from wetwell.forecast.forecaster import Forecaster
from wetwell.forecast.report import ablation, score_forecaster

H = 4
TAUS = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)


@pytest.fixture(scope="module")
def split(series_40d: pd.Series) -> tuple[np.ndarray, np.ndarray]:
    day = 720
    test = (np.arange(len(series_40d)) // day) % 5 == 2  # every fifth day held out
    return training_rows(test, H, day), test


@pytest.fixture(scope="module")
def scores(series_40d: pd.Series, split: tuple[np.ndarray, np.ndarray]) -> dict[str, dict]:
    train, test = split
    out = {}
    for kind in ("gbt", "lqr", "cond_by_hour", "persistence"):
        f = Forecaster(kind, horizon=H, quantiles=TAUS, n_lags=8, max_rows=4000 if kind == "lqr" else None)
        out[kind] = score_forecaster(f.fit(series_40d, train), series_40d, test)
    return out


def _per_lead(s: dict, key: str) -> np.ndarray:
    return np.array([r[key] for r in s["per_lead"]], dtype=float)


def test_crps_ranking_gbt_lqr_condbyhour(scores: dict[str, dict]) -> None:
    g, lq, cb = (_per_lead(scores[k], "crps_m3h") for k in ("gbt", "lqr", "cond_by_hour"))
    assert (g < lq).all(), (g, lq)
    assert (lq < cb).all(), (lq, cb)


def test_gbt_median_beats_persistence_beyond_lead_1(scores: dict[str, dict]) -> None:
    g, p = _per_lead(scores["gbt"], "mae_m3h"), _per_lead(scores["persistence"], "mae_m3h")
    assert (g[1:] < p[1:]).all(), (g, p)
    assert scores["persistence"]["calibration_dev"] is None


def test_gbt_calibrated_within_3_points(scores: dict[str, dict]) -> None:
    dev = scores["gbt"]["calibration_dev"]
    assert set(dev) == {f"{t:.2f}" for t in TAUS}
    assert max(abs(v) for v in dev.values()) <= 0.03, dev


def test_sharpness_widens_with_coverage(scores: dict[str, dict]) -> None:
    w = scores["gbt"]["sharpness_m3h"]
    widths = [w[c] for c in sorted(w)]
    assert list(w) and all(b > a > 0 for a, b in zip(widths, widths[1:], strict=False))


def test_ablation_lags_beat_calendar(series_40d: pd.Series, split: tuple[np.ndarray, np.ndarray]) -> None:
    train, test = split
    table = ablation(series_40d, train, test, n_lags=8, quantiles=(0.1, 0.5, 0.9), max_rows=4000).set_index(
        "model"
    )
    assert list(table.index) == [f"M{i}" for i in range(1, 11)]
    assert table.loc["M3", "mae_m3h"] < table.loc["M4", "mae_m3h"]
    assert table.loc["M3", "crps_m3h"] < table.loc["M4", "crps_m3h"]
    assert table.loc["M10", "mae_m3h"] < table.loc["M1", "mae_m3h"]
    assert table.loc["M1", "paper_mae_m3h"] == 1428 and table.loc["M10", "paper_crps_m3h"] == 535
