"""Episode forecasts: the contract's columns, and no model sees the period it forecasts."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wetwell.forecast import io
from wetwell.forecast.episodes import episode_forecasts, fc_columns, near, out_of_sample_rows, training_rows
from wetwell.forecast.forecaster import Forecaster

H = 3


def test_purge_window_by_hand() -> None:
    held = np.zeros(12, dtype=bool)
    held[5] = True
    # rows 3, 4 target row 5 within H=2; rows 6, 7, 8 read it within 3 steps of history
    np.testing.assert_array_equal(np.flatnonzero(near(held, before=2, after=3)), [3, 4, 5, 6, 7, 8])
    train = training_rows(held, horizon=2, history=3)
    assert not train[3:9].any() and train[:3].all() and train[9:].all()


def _make() -> Forecaster:
    return Forecaster("gbt", horizon=H, quantiles=(0.25, 0.5, 0.75), n_lags=3, params={"n_estimators": 25})


@pytest.fixture(scope="module")
def folder(tmp_path_factory: pytest.TempPathFactory, series_40d: pd.Series) -> Path:
    d = tmp_path_factory.mktemp("ingest")
    io.write_virtual_ingest(d, series_40d.iloc[: 16 * 720], episode_days=1.0, gaps=2, seed=4)
    return d


def _run(series: pd.Series, eps: pd.DataFrame) -> pd.DataFrame:
    test, _ = out_of_sample_rows(pd.DatetimeIndex(series.index), eps)
    frame, report = episode_forecasts(series, eps, _make, test, n_folds=2)
    assert len(report["folds"]) == 3  # test model + 2 training folds
    return frame


def test_columns_and_completeness(folder: Path) -> None:
    series, _ = io.load_grid_inflow(folder)
    eps = io.load_episodes(folder)
    assert eps is not None
    frame = _run(series, eps)
    assert list(frame.columns) == ["episode_id", "step", *fc_columns((0.25, 0.5, 0.75), H)]
    assert frame.columns[2] == "fc_q25_k1" and frame.columns[-1] == f"fc_q75_k{H}"
    assert len(frame) == len(eps) and not frame.isna().any().any()
    q25, q50, q75 = (frame[[f"fc_q{p}_k{k}" for k in range(1, H + 1)]].to_numpy() for p in ("25", "50", "75"))
    assert (q25 <= q50).all() and (q50 <= q75).all()


def test_training_episode_forecasts_ignore_test_period_values(folder: Path) -> None:
    """Scale the intake inside the test spans: out-of-fold training forecasts do not move,
    except where an issue time's own input window (one day back) reaches into a test span."""
    series, _ = io.load_grid_inflow(folder)
    eps = io.load_episodes(folder)
    assert eps is not None
    index = pd.DatetimeIndex(series.index)
    test, _ = out_of_sample_rows(index, eps)
    changed = series.copy()
    changed[test] = changed[test] * 3.0
    a, b = _run(series, eps), _run(changed, eps)
    pos = index.get_indexer(pd.DatetimeIndex(eps["timestamp"]))
    window_hits_test = near(test, before=0, after=720)[pos]
    free = (eps["split"] == "train").to_numpy() & ~window_hits_test
    assert free.sum() > 1000
    cols = a.columns[2:]
    np.testing.assert_array_equal(a.loc[free, cols].to_numpy(), b.loc[free, cols].to_numpy())
    # The test episodes' forecasts do react (the check can fail).
    is_test = (eps["split"] == "test").to_numpy()
    assert not np.allclose(a.loc[is_test, cols].to_numpy(), b.loc[is_test, cols].to_numpy())
