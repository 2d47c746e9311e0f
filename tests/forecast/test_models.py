"""The quantile regressors against independent references; no crossing; save/load; fast path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm
from statsmodels.regression.quantile_regression import QuantReg

from wetwell.forecast.forecaster import Forecaster, load_forecaster
from wetwell.forecast.metrics import pinball
from wetwell.forecast.models import CondByHour, GradientBoosted, LinearQuantile

TAUS = (0.1, 0.5, 0.9)


def test_lqr_recovers_known_linear_quantiles() -> None:
    """y = 2 + 3x + (1 + x) ε, ε ~ N(0, 1): the τ-quantile is 2 + z_τ + (3 + z_τ) x."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 4, 6000)
    y = 2 + 3 * x + (1 + x) * rng.standard_normal(x.size)
    m = LinearQuantile(TAUS)
    m.fit(x[:, None], y)
    assert m.coef is not None
    for a, tau in enumerate(TAUS):
        z = norm.ppf(tau)
        assert m.coef[a, 0] == pytest.approx(2 + z, abs=0.15)
        assert m.coef[a, 1] == pytest.approx(3 + z, abs=0.1)


def test_cond_by_hour_is_lqr_on_hour_dummies() -> None:
    rng = np.random.default_rng(1)
    hour = rng.uniform(0, 24, 2400)
    y = 1000 + 200 * np.sin(hour / 24 * 2 * np.pi) + rng.normal(0, 50, hour.size)
    m = CondByHour(TAUS)
    m.fit(hour[:, None], y)
    dummies = (np.floor(hour)[:, None] == np.arange(24)[None, :]).astype(float)
    got = m.predict(hour[:, None])
    for a, tau in enumerate(TAUS):
        ref = dummies @ QuantReg(y, dummies).fit(q=tau).params  # one coefficient per hour
        # The LQR optimum is not unique between order statistics: compare the objective.
        loss_ours = pinball(y, got[:, a : a + 1], [tau]).sum()
        loss_lqr = pinball(y, ref[:, None], [tau]).sum()
        assert loss_ours <= loss_lqr * (1 + 1e-4)
        np.testing.assert_allclose(got[:, a], ref, atol=10.0)


def test_predicted_quantiles_never_cross() -> None:
    rng = np.random.default_rng(2)
    x = rng.normal(size=(3000, 3))
    y = x[:, 0] + rng.normal(size=3000) * 0.1
    taus = (0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95)
    for model in (LinearQuantile(taus), GradientBoosted(taus, {"n_estimators": 30, "min_data_in_leaf": 20})):
        model.fit(x, y)
        q = model.predict(rng.normal(size=(2000, 3)) * 3)
        assert (np.diff(q, axis=1) >= 0).all()
    # Crossing coefficients on purpose: predict must still return sorted quantiles.
    crossing = LinearQuantile((0.1, 0.9), coef=np.array([[0.0, 1.0], [0.0, -1.0]]))
    q = crossing.predict(np.array([[2.0], [-2.0]]))
    np.testing.assert_array_equal(q, [[-2.0, 2.0], [-2.0, 2.0]])


@pytest.fixture(scope="module")
def gbt(series_40d: pd.Series) -> Forecaster:
    rows = np.zeros(len(series_40d), dtype=bool)
    rows[: 20 * 720] = True
    return Forecaster("gbt", horizon=5, quantiles=(0.1, 0.5, 0.9), n_lags=4, params={"n_estimators": 40}).fit(
        series_40d, rows
    )


def test_fast_single_issue_path_equals_batch_predict(gbt: Forecaster, series_40d: pd.Series) -> None:
    w = series_40d.to_numpy()
    need = gbt.history_steps
    for end in (25 * 720, 30 * 720 + 17, len(w) - 1):
        one = gbt.predict_one(w[end - need + 1 : end + 1], series_40d.index[end])
        at = np.zeros(len(w), dtype=bool)
        at[end] = True
        _, batch, _ = gbt.predict_array(series_40d, at)
        assert one.shape == (3, 5)
        np.testing.assert_allclose(one, batch[0].T, rtol=1e-12, atol=1e-9)


def test_predict_one_fills_missing_history(gbt: Forecaster, series_40d: pd.Series) -> None:
    w = series_40d.to_numpy()[-gbt.history_steps :].copy()
    w[-3:] = np.nan  # the last three readings lost: forecast from the value before them
    q = gbt.predict_one(w, series_40d.index[-1])
    assert np.isfinite(q).all()
    with pytest.raises(Exception, match="needs the last"):
        gbt.predict_one(w[:10], series_40d.index[-1])


@pytest.mark.parametrize("kind", ["gbt", "lqr", "cond_by_hour", "persistence"])
def test_save_load_round_trip(kind: str, series_40d: pd.Series, tmp_path: Path) -> None:
    s = series_40d.iloc[: 6 * 720]
    f = Forecaster(kind, horizon=3, quantiles=TAUS, n_lags=3, params={"n_estimators": 20}, max_rows=2000).fit(
        s
    )
    f.save(tmp_path / kind)
    g = load_forecaster(tmp_path, kind)
    assert g.step_s == 120.0 and g.history_steps == 720 and g.features == f.features
    a = f.predict_quantiles(s)
    b = g.predict_quantiles(s)
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == ["q0.10", "q0.50", "q0.90"]
    assert a.index.names == ["issue_time", "lead"]
    if kind == "persistence":
        row = a.dropna().iloc[0]
        assert row.nunique() == 1


def test_parallel_lead_fits_equal_serial_fits(series_40d: pd.Series) -> None:
    # Leads fitted side by side (threads, one LightGBM thread each) must give the same
    # boosters as one after the other, in lead order.
    s = series_40d.iloc[: 8 * 720]
    kw = {"horizon": 4, "quantiles": TAUS, "n_lags": 3, "params": {"n_estimators": 15}, "max_rows": 3000}
    serial = Forecaster("gbt", n_jobs=1, **kw).fit(s)  # type: ignore[arg-type]
    parallel = Forecaster("gbt", n_jobs=3, **kw).fit(s)  # type: ignore[arg-type]
    for a, b in zip(serial.regressors, parallel.regressors, strict=True):
        assert isinstance(a, GradientBoosted) and isinstance(b, GradientBoosted)
        assert [x.model_to_string() for x in a.boosters] == [x.model_to_string() for x in b.boosters]
    pd.testing.assert_frame_equal(serial.predict_quantiles(s), parallel.predict_quantiles(s))

    def rows(report: dict) -> dict:  # what was fitted (the CPU seconds per stage differ by nature)
        return {k: v for k, v in report.items() if k != "cpu_s"}

    assert rows(serial.fit_report) == rows(parallel.fit_report)
    assert set(serial.fit_report["cpu_s"]) == {"fit"}  # no calibration window, no refit


def test_one_binned_dataset_serves_every_quantile() -> None:
    # The training parameters must not ask for another binning than the shared Dataset's:
    # with the raw data freed, LightGBM raises instead of silently re-binning per quantile.
    import lightgbm as lgb

    from wetwell.forecast.models import DATASET_PARAMS

    rng = np.random.default_rng(5)
    x = rng.normal(size=(3000, 4))
    y = x @ [1.0, -2.0, 0.5, 0.0] + rng.normal(size=3000)
    g = GradientBoosted(TAUS, {"n_estimators": 5}, seed=3)
    data = lgb.Dataset(x, y, free_raw_data=True, params=dict(DATASET_PARAMS)).construct()
    for tau in TAUS:
        lgb.train(g._lgb_params(tau), data, num_boost_round=5)
    changed = {**g._lgb_params(0.5), "max_bin": 63}
    with pytest.raises(lgb.basic.LightGBMError):
        lgb.train(changed, data, num_boost_round=5)


def test_a_bagged_gbt_is_the_mean_of_its_seeded_members(tmp_path: Path) -> None:
    """params n_bags = 2: the quantiles are the mean of two GBTs with seeds s and s + BAG_SEED_STEP
    (fitted here on their own), and the mean's pinball loss is at most the members' mean (convexity)."""
    from wetwell.forecast.metrics import crps_quantiles, rearrange
    from wetwell.forecast.models import BAG_SEED_STEP

    rng = np.random.default_rng(8)
    x = rng.normal(size=(3000, 4))
    y = x[:, 0] + np.sin(2 * x[:, 1]) + rng.normal(0.0, 0.5, 3000) * (1 + np.abs(x[:, 2]))
    taus = (0.1, 0.5, 0.9)
    p = {"n_estimators": 30, "min_data_in_leaf": 30, "feature_fraction": 0.5}
    bag = GradientBoosted(taus, {**p, "n_bags": 2}, seed=3)
    bag.fit(x[:2000], y[:2000])
    assert bag.n_bags == 2 and len(bag.boosters) == 6
    members = []
    for seed in (3, 3 + BAG_SEED_STEP):
        m = GradientBoosted(taus, p, seed=seed)
        m.fit(x[:2000], y[:2000])
        members.append(
            np.column_stack([b.predict(x[2000:]) for b in m.boosters]) + m._offset(x[2000:])[:, None]
        )
    np.testing.assert_allclose(bag.predict(x[2000:]), rearrange((members[0] + members[1]) / 2), rtol=1e-12)
    assert not np.allclose(members[0], members[1])  # the seeds differ (feature_fraction 0.5)
    scores = [crps_quantiles(y[2000:], rearrange(m), taus) for m in members]
    assert crps_quantiles(y[2000:], bag.predict(x[2000:]), taus) <= np.mean(scores) + 1e-12
    one = GradientBoosted(taus, p, seed=3)
    one.fit(x[:2000], y[:2000])
    np.testing.assert_array_equal(one.predict(x[2000:]), rearrange(members[0]))  # 1 bag: as before


def test_a_bagged_forecaster_serves_one_row_as_the_batch_and_reloads(
    series_40d: pd.Series, tmp_path: Path
) -> None:
    f = Forecaster(
        "gbt",
        horizon=3,
        quantiles=(0.1, 0.5, 0.9),
        n_lags=3,
        n_jobs=1,
        params={"n_estimators": 20, "n_bags": 2},
    ).fit(series_40d.iloc[:3000])
    w = series_40d.to_numpy()
    rows = np.zeros(len(w), dtype=bool)
    rows[3100:3400:37] = True
    _, q, _ = f.predict_array(series_40d, rows)
    f.save(tmp_path / "bag")
    g = load_forecaster(tmp_path / "bag")
    assert all(r.n_bags == 2 for r in g.regressors)
    for j, i in enumerate(np.flatnonzero(rows)):
        for m in (f, g):
            one = m.predict_one(w[i - m.history_steps + 1 : i + 1], series_40d.index[i])
            np.testing.assert_allclose(one, q[j].T, rtol=1e-9, atol=1e-6)
