"""Rain features: window sums against brute force, the gauge on the grid, the forecaster with rain."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wetwell.config import RainSource, load_station
from wetwell.errors import DataError
from wetwell.forecast import features as ft
from wetwell.forecast.forecaster import Forecaster, load_forecaster
from wetwell.forecast.io import load_rain, virtual_intake_and_rain
from wetwell.station.intake import RainGauge

STATION = Path(__file__).resolve().parents[2] / "stations" / "default.yaml"


@pytest.fixture(scope="module")
def wet() -> tuple[pd.Series, pd.DataFrame]:
    model = load_station(STATION).virtual.intake
    return virtual_intake_and_rain(
        model, "2024-01-01", 30, 900.0, np.random.default_rng(5), gauge=RainGauge()
    )


RAIN_FEATS = (*ft.all_features(3), "rain_1h", "rain_12h", "rain_fc")


def small_forecaster(kind: str, **kw: object) -> Forecaster:
    """A 4-lead forecaster of three quantiles on every rain input, small trees (tests' size)."""
    args: dict = {"horizon": 4, "quantiles": (0.1, 0.5, 0.9), "n_lags": 3, "features": RAIN_FEATS}
    return Forecaster(kind, **{**args, "params": {"n_estimators": 30}, **kw})


def test_rain_sums_match_a_loop_and_look_only_backward() -> None:
    rng = np.random.default_rng(0)
    n, step_s = 300, 900.0
    w = rng.uniform(100, 200, n)
    r, fc = rng.exponential(1.0, n), rng.exponential(1.0, n)
    idx = np.arange(120, 280, 7)
    names = ("rain_1h", "rain_6h", "rain_fc")
    x = ft.feature_block(w, 0, step_s, idx, [1, 3], names, exog={"rain_mm_h": r, "rain_fc_mm_h": fc})
    dt_h = step_s / 3600
    for a, k in enumerate([1, 3]):
        for j, i in enumerate(idx):
            assert x[a, j, 0] == pytest.approx(r[i - 3 : i + 1].sum() * dt_h, abs=1e-6)
            assert x[a, j, 1] == pytest.approx(r[i - 23 : i + 1].sum() * dt_h, abs=1e-6)
            assert x[a, j, 2] == pytest.approx(fc[i + 1 : i + 1 + k].sum() * dt_h, abs=1e-6)
    # Past sums do not move when the gauge after the issue row changes.
    r2 = r.copy()
    r2[idx[0] + 1 :] += 50
    x2 = ft.feature_block(w, 0, step_s, idx[:1], [1], names[:2], exog={"rain_mm_h": r2, "rain_fc_mm_h": fc})
    np.testing.assert_array_equal(x2[0, 0], x[0, 0, :2])
    with pytest.raises(DataError, match="rain_mm_h"):
        ft.feature_block(w, 0, step_s, idx, [1], names[:1])


def test_rain_on_grid_keeps_the_depth_across_steps() -> None:
    """5-min gauge onto a 15-min grid and hourly gauge onto it: the same millimetres."""
    rng = np.random.default_rng(1)
    t5 = pd.date_range("2024-01-01", periods=12 * 24, freq="5min", tz="UTC")
    r5 = pd.Series(rng.exponential(2.0, t5.size) * (rng.random(t5.size) < 0.3), index=t5)
    grid = pd.date_range("2024-01-01", periods=4 * 24, freq="15min", tz="UTC")
    g = ft.rain_on_grid(r5, grid)
    assert np.nansum(g) * 0.25 == pytest.approx(r5.sum() * 5 / 60, abs=1e-4)
    np.testing.assert_allclose(g, r5.to_numpy().reshape(-1, 3).mean(axis=1), atol=1e-5)
    r60 = pd.Series(
        rng.exponential(1.0, 24), index=pd.date_range("2024-01-01", periods=24, freq="h", tz="UTC")
    )
    np.testing.assert_allclose(ft.rain_on_grid(r60, grid), np.repeat(r60.to_numpy(), 4), atol=1e-5)
    holed = r5.copy()
    holed.iloc[10] = np.nan
    h = ft.rain_on_grid(holed, grid)
    assert np.isnan(h[3]) and np.isfinite(np.delete(h, 3)).all()


def test_rain_lowers_the_crps_of_storm_leads(wet: tuple[pd.Series, pd.DataFrame]) -> None:
    """On the virtual station, the rain forecast helps the long leads (the storms it foretells)."""
    s, rain = wet
    n = len(s)
    train = np.zeros(n, dtype=bool)
    train[: int(0.7 * n)] = True
    test = np.zeros(n, dtype=bool)
    test[int(0.7 * n) + 8 :] = True
    base = ft.all_features(3)
    kw = dict(horizon=8, quantiles=(0.1, 0.5, 0.9), n_lags=3, n_jobs=2, params={"n_estimators": 60})
    scores = {}
    for label, feats in {"none": base, "fc": (*base, "rain_1h", "rain_3h", "rain_fc")}.items():
        f = Forecaster("gbt", features=feats, **kw).fit(s, train, exog=rain)
        _, q, _ = f.predict_array(s, test, exog=rain)
        idx = np.flatnonzero(test)
        y = ft.targets(s.to_numpy(), idx, 8)
        ok = np.isfinite(y)
        scores[label] = float(
            2 * np.mean(np.maximum(0.5 * (y[ok] - q[ok, -1, 1]), -0.5 * (y[ok] - q[ok, -1, 1])))
        )
    assert scores["fc"] < 0.95 * scores["none"]


def test_predict_one_with_rain_equals_the_batch_path(
    wet: tuple[pd.Series, pd.DataFrame], tmp_path: Path
) -> None:
    s, rain = wet
    f = small_forecaster("gbt", n_jobs=1, calibration_frac=0.2).fit(s, exog=rain)
    f.save(tmp_path / "m")
    f = load_forecaster(tmp_path / "m")
    w, r, fc = s.to_numpy(), rain["rain_mm_h"].to_numpy(), rain["rain_fc_mm_h"].to_numpy()
    rows = np.zeros(len(w), dtype=bool)
    rows[np.arange(300, len(w) - 10, 97)] = True
    _, q, _ = f.predict_array(s, rows, exog=rain)
    need = f.history_steps
    for j, i in enumerate(np.flatnonzero(rows)):
        one = f.predict_one(w[i - need + 1 : i + 1], s.index[i], r[i - need + 1 : i + 1], fc[i + 1 : i + 5])
        np.testing.assert_allclose(one, q[j].T, rtol=1e-9, atol=1e-6)
    with pytest.raises(DataError, match="rain_history_mm_h"):
        f.predict_one(w[-need:], s.index[-1])


def test_load_rain_from_a_file_of_its_own_step(tmp_path: Path, wet: tuple[pd.Series, pd.DataFrame]) -> None:
    _, rain = wet
    hourly = rain.resample("1h").mean()
    hourly.reset_index().rename(columns={"rain_mm_h": "Regen", "rain_fc_mm_h": "Prognose"}).to_csv(
        tmp_path / "gauge.csv", index=False
    )
    src = RainSource(file="gauge.csv", column="Regen", forecast_column="Prognose")
    got = load_rain(tmp_path, src, tmp_path)
    assert list(got.columns) == ["rain_mm_h", "rain_fc_mm_h"] and len(got) == len(hourly)
    with pytest.raises(DataError, match="Regen"):
        load_rain(tmp_path, RainSource(file="gauge.csv", column="Regen2"), tmp_path)
    with pytest.raises(DataError, match="not found"):
        load_rain(tmp_path, RainSource(file="nope.csv"), tmp_path)


def test_a_muted_gbt_never_reads_its_muted_column() -> None:
    """GradientBoosted(muted=...) fits as if the column were absent: no split, zero base slope."""
    from wetwell.forecast.models import GradientBoosted

    rng = np.random.default_rng(3)
    x = rng.normal(size=(2000, 3))
    y = 2.0 * x[:, 0] + 3.0 * x[:, 2] + rng.normal(0.0, 0.1, 2000)  # the muted column 2 explains most
    g = GradientBoosted((0.1, 0.5, 0.9), {"n_estimators": 20, "min_data_in_leaf": 20}, muted=(2,))
    g.fit(x, y)
    assert g.base is not None and g.base[3] == 0.0 and abs(g.base[1] - 2.0) < 0.3
    for b in g.boosters:
        assert b.feature_importance()[2] == 0
    moved = x.copy()
    moved[:, 2] = rng.normal(size=2000) * 100
    np.testing.assert_array_equal(g.predict(moved), g.predict(x))
    full = GradientBoosted((0.1, 0.5, 0.9), {"n_estimators": 20, "min_data_in_leaf": 20})
    full.fit(x, y)
    assert all(b.feature_importance()[2] > 0 for b in full.boosters)


def test_auto_chooses_the_rain_forecast_per_lead_and_serves_it(
    wet: tuple[pd.Series, pd.DataFrame], tmp_path: Path
) -> None:
    """With rain_fc among the features, each lead's choice is the best of every candidate on the
    window, with and without it (the GBT without it: of the start the window prefers among those
    that read it); the kept GBT serves the same forecasts batch, one-row and reloaded."""
    from wetwell.forecast.models import Blend

    s, rain = wet
    feats = RAIN_FEATS
    f = small_forecaster("auto", n_jobs=2, calibration_frac=0.3).fit(s, exog=rain)
    col = feats.index("rain_fc")
    muted_leads = 0
    for e, reg in zip(f.calibration["per_lead"], f.regressors, strict=True):
        choices = e["crps_by_choice_m3h"]
        reading = {c: v for c, v in choices.items() if "no_rain" not in c}
        assert set(reading) == {"linear/0"} | {f"{a}/{w}" for a in ("linear", "flat") for w in ("0.5", "1")}
        first = min(reading, key=lambda c: reading[c])
        muted = set(choices) - set(reading)
        if first == "linear/0":  # the LQR alone beat every GBT: no twin is fitted
            assert not muted and e["crps_rain_fc_m3h"]["without"] is None
        else:  # one twin, of the start preferred among those reading the forecast
            start = first.split("/")[0]
            assert muted == {f"{start}-no_rain_fc/{w}" for w in ("0.5", "1")}
            muted_leads += 1
        best = min(choices, key=lambda c: choices[c])
        assert isinstance(reg, Blend) and not reg.trees
        if e["weight_gbt"] > 0:
            assert best == f"{e['gbt_start']}{'' if e['rain_fc'] else '-no_rain_fc'}/{e['weight_gbt']:g}"
            assert reg.gbt.muted == (() if e["rain_fc"] else (col,))
        assert e["crps_rain_fc_m3h"]["with"] == min(reading.values())
    assert muted_leads > 0  # the case is built so that the twin is fitted and scored
    w, r, fc = s.to_numpy(), rain["rain_mm_h"].to_numpy(), rain["rain_fc_mm_h"].to_numpy()
    rows = np.zeros(len(w), dtype=bool)
    rows[np.arange(300, len(w) - 10, 131)] = True
    _, q, _ = f.predict_array(s, rows, exog=rain)
    f.save(tmp_path / "m")
    g = load_forecaster(tmp_path / "m")
    assert [getattr(r.gbt, "muted", ()) for r in g.regressors] == [r.gbt.muted for r in f.regressors]
    need = g.history_steps
    for j, i in enumerate(np.flatnonzero(rows)):
        one = g.predict_one(w[i - need + 1 : i + 1], s.index[i], r[i - need + 1 : i + 1], fc[i + 1 : i + 5])
        np.testing.assert_allclose(one, q[j].T, rtol=1e-9, atol=1e-6)


def test_a_gbt_saved_before_the_rain_choice_reads_every_column(tmp_path: Path) -> None:
    """A lead model without the "muted" key (saved before) loads as reading every column."""
    import json

    from wetwell.forecast.forecaster import MANIFEST

    rng = np.random.default_rng(4)
    t = pd.date_range("2024-01-01", periods=3000, freq="15min", tz="UTC")
    s = pd.Series(1000 + 200 * np.sin(np.arange(3000) / 96 * 2 * np.pi) + rng.normal(0, 20, 3000), index=t)
    f = Forecaster(
        "gbt", horizon=2, quantiles=(0.1, 0.5, 0.9), n_lags=3, n_jobs=1, params={"n_estimators": 10}
    )
    f.fit(s)
    path = f.save(tmp_path / "old")
    man = json.loads(path.read_text())
    for state in man["lead_models"]:
        state.pop("muted")
    (tmp_path / "old" / MANIFEST).write_text(json.dumps(man))
    g = load_forecaster(tmp_path / "old")
    assert all(r.muted == () for r in g.regressors)
    w = s.to_numpy()
    np.testing.assert_allclose(
        g.predict_one(w[-g.history_steps :], t[-1]), f.predict_one(w[-f.history_steps :], t[-1])
    )


def test_the_twin_without_the_rain_forecast_learns_from_the_rows_of_its_start(
    wet: tuple[pd.Series, pd.DataFrame], monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``max_rows`` drawing a subsample per lead, the twin that does not read the rain forecast
    is fitted on the very rows (targets and every other column) its rain-reading start was fitted on:
    the choice between them compares the inputs, not two draws of rows."""
    from wetwell.forecast.models import GradientBoosted

    fits: list[tuple[tuple[int, ...], np.ndarray, np.ndarray]] = []
    real_fit = GradientBoosted.fit

    def recording_fit(self: GradientBoosted, x: np.ndarray, y: np.ndarray) -> None:
        fits.append((self.muted, x.copy(), y.copy()))
        real_fit(self, x, y)

    monkeypatch.setattr(GradientBoosted, "fit", recording_fit)
    s, rain = wet
    col = RAIN_FEATS.index("rain_fc")
    f = small_forecaster("auto", n_jobs=1, calibration_frac=0.3, max_rows=400).fit(s, exog=rain)
    # the fits in order: two candidates per lead reading the rain forecast, then the twins, then
    # the chosen members on every row
    h = 4
    n_twins = sum(any("no_rain" in c for c in e["crps_by_choice_m3h"]) for e in f.calibration["per_lead"])
    assert n_twins > 0, "the case should fit at least one twin"
    reading = [(x, y) for muted, x, y in fits[: 2 * h]]
    assert not any(muted for muted, _, _ in fits[: 2 * h])
    twins = [(x, y) for muted, x, y in fits[2 * h : 2 * h + n_twins]]
    assert all(muted == (col,) for muted, _, _ in fits[2 * h : 2 * h + n_twins])
    for x, y in twins:  # the column is zeroed inside the twin's fit (GradientBoosted.muted)
        assert len(y) == 400
        assert any(np.array_equal(yr, y) and np.array_equal(xr, x) for xr, yr in reading), (
            "a twin was fitted on rows no rain-reading candidate saw"
        )
