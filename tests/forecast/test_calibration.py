"""Conformal calibration, the per-lead model choice, local-time calendar and the saved form."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pytest

from tests.forecast.conftest import intake
from wetwell.errors import ConfigError
from wetwell.forecast import features as ft
from wetwell.forecast import metrics as mt
from wetwell.forecast.forecaster import Forecaster, load_forecaster

TAUS = (0.05, 0.25, 0.5, 0.75, 0.95)


@pytest.fixture(scope="module")
def s15() -> pd.Series:
    return intake(30, step_s=900.0, seed=11)


def _worst(f: Forecaster, s: pd.Series, rows: np.ndarray) -> float:
    _, q, _ = f.predict_array(s, rows)
    idx = np.flatnonzero(rows)
    w = s.to_numpy()
    worst = 0.0
    for a, k in enumerate(f.leads):
        y = ft.targets(w, idx, k)
        ok = np.isfinite(y) & np.isfinite(q[:, a, :]).all(axis=1)
        worst = max(worst, float(np.abs(mt.calibration_deviation(y[ok], q[ok, a, :], f.quantiles)).max()))
    return worst


def test_calendar_follows_the_local_clock_across_dst() -> None:
    """Hour, weekday and month on Lisbon's wall clock, checked against zoneinfo."""
    times = pd.date_range("2024-03-30 22:00", "2024-03-31 03:00", freq="30min", tz="UTC")
    times = times.append(pd.date_range("2024-10-26 23:00", "2024-10-27 02:30", freq="30min", tz="UTC"))
    cal = ft.calendar_of(times.as_unit("ns").asi8, "Europe/Lisbon")
    for t, h, wd, m in zip(times, cal["hour"], cal["weekday"], cal["month"], strict=True):
        local = datetime.fromtimestamp(t.timestamp(), tz=UTC).astimezone(ZoneInfo("Europe/Lisbon"))
        assert h == pytest.approx(local.hour + local.minute / 60)
        assert wd == local.weekday() and m == local.month
    utc = ft.calendar_of(times.as_unit("ns").asi8)
    assert not np.array_equal(utc["hour"], cal["hour"])  # summer time: one hour ahead
    with pytest.raises(ConfigError, match="Mars/Olympus"):
        ft.calendar_of(times.as_unit("ns").asi8, "Mars/Olympus")


def test_conformal_shift_calibrates_out_of_sample_after_a_change(s15: pd.Series) -> None:
    """The noise grows twentyfold from 45 % of the record on (a wet season): models fitted on the
    mix are too narrow later; the shift, drawn on the latest in-sample days, fixes it on the days after."""
    n = len(s15)
    sd = np.where(np.arange(n) < 0.45 * n, 30.0, 600.0)
    s = s15 + np.random.default_rng(0).normal(0.0, 1.0, n) * sd
    fit_rows = np.zeros(n, dtype=bool)
    fit_rows[: int(0.7 * n)] = True
    test = np.zeros(n, dtype=bool)
    test[int(0.7 * n) + 8 :] = True
    kw = dict(horizon=4, quantiles=TAUS, n_lags=3, params={"min_data_in_leaf": 50}, n_jobs=1)
    raw = Forecaster("gbt", **kw).fit(s, fit_rows)
    cal = Forecaster("gbt", calibration_frac=0.3, **kw).fit(s, fit_rows)
    before, after = _worst(raw, s, test), _worst(cal, s, test)
    assert before > 0.08  # measured 11.8 points
    assert after < 0.06 and after < before / 2  # measured 4.2 points (860 rows: ±1.5 points of noise)
    assert cal.calibration["rows"] > 0 and len(cal.calibration["per_lead"]) == 4
    assert cal.offsets_m3h.shape == (4, len(TAUS)) and cal.offsets_m3h.any()
    assert (np.diff(cal.predict_array(s, test)[1], axis=2) >= 0).all()  # still sorted


def test_auto_chooses_the_best_weight_and_serves_it_fast(s15: pd.Series, tmp_path: Path) -> None:
    f = Forecaster("auto", horizon=4, quantiles=TAUS, n_lags=3, calibration_frac=0.3, n_jobs=2).fit(s15)
    for e in f.calibration["per_lead"]:
        scores = {float(k): v for k, v in e["crps_by_weight_m3h"].items()}
        assert e["weight_gbt"] == min(scores, key=lambda w: scores[w])
        # every candidate: the LQR, and both GBT starts alone and in the mean with the LQR
        choices = e["crps_by_choice_m3h"]
        assert set(choices) == {"linear/0", "linear/0.5", "linear/1", "flat/0.5", "flat/1"}
        best = min(choices, key=lambda c: choices[c])
        assert best.endswith(f"/{e['weight_gbt']:g}")
        if e["weight_gbt"] > 0:
            assert best == f"{e['gbt_start']}/{e['weight_gbt']:g}"
    w = s15.to_numpy()
    rows = np.zeros(len(w), dtype=bool)
    rows[-200::17] = True
    _, q, _ = f.predict_array(s15, rows)
    for j, i in enumerate(np.flatnonzero(rows)):
        one = f.predict_one(w[i - f.history_steps + 1 : i + 1], s15.index[i])
        np.testing.assert_allclose(one, q[j].T, rtol=1e-9, atol=1e-6)
    f.save(tmp_path / "auto")
    g = load_forecaster(tmp_path / "auto")
    i = int(np.flatnonzero(rows)[0])
    np.testing.assert_allclose(
        g.predict_one(w[i - g.history_steps + 1 : i + 1], s15.index[i]), q[0].T, rtol=1e-9, atol=1e-6
    )


def test_a_format_1_manifest_predicts_as_before(s15: pd.Series, tmp_path: Path) -> None:
    """Models saved before calibration and time zones load as UTC with no shift."""
    f = Forecaster("lqr", horizon=3, quantiles=TAUS, n_lags=3).fit(s15)
    path = f.save(tmp_path / "old")
    man = json.loads(path.read_text())
    for key in ("timezone", "calibration_frac", "offsets_m3h", "calibration"):
        man.pop(key)
    man["format_version"] = 1
    path.write_text(json.dumps(man))
    g = load_forecaster(tmp_path / "old")
    assert g.timezone == "UTC" and not g.offsets_m3h.any()
    np.testing.assert_allclose(g.predict_array(s15)[1], f.predict_array(s15)[1], equal_nan=True)


def test_recalibrate_follows_a_shift_of_the_intake(s15: pd.Series) -> None:
    """After the intake steps up by 15 %, redrawing the shifts on recent days re-centres the median."""
    n = len(s15)
    f = Forecaster("lqr", horizon=2, quantiles=TAUS, n_lags=3, calibration_frac=0.25).fit(s15.iloc[: n // 2])
    shifted = s15.copy()
    shifted.iloc[n // 2 :] *= 1.15
    recent = np.zeros(n, dtype=bool)
    recent[n // 2 + 96 : 3 * n // 4] = True
    later = np.zeros(n, dtype=bool)
    later[3 * n // 4 + 2 :] = True

    def below_median(model: Forecaster) -> float:
        _, q, _ = model.predict_array(shifted, later)
        y = ft.targets(shifted.to_numpy(), np.flatnonzero(later), 1)
        ok = np.isfinite(y)
        return float((y[ok] < q[ok, 0, TAUS.index(0.5)]).mean())

    before = below_median(f)
    f.recalibrate(shifted, recent)
    after = below_median(f)
    assert abs(after - 0.5) < abs(before - 0.5)
    assert abs(after - 0.5) < 0.1
    assert f.calibration["fitted_window"] is not None


def test_day_block_bootstrap_brackets_the_ratio() -> None:
    rng = np.random.default_rng(0)
    day = np.repeat(np.arange(40), 24)
    den = rng.gamma(2.0, 50.0, size=(day.size, 3))
    num = den * np.array([0.8, 1.0, 1.2]) * rng.lognormal(0, 0.1, size=den.shape)
    ratio, lo, hi = mt.day_block_ratio(num, den, day, 500, np.random.default_rng(1))
    np.testing.assert_allclose(ratio, num.sum(0) / den.sum(0))
    assert (lo < ratio).all() and (ratio < hi).all()
    assert hi[0] < 1.0 < lo[2]  # 0.8 and 1.2 are told apart from 1
    # one row per day: wider than with 24 rows per day
    _, lo1, hi1 = mt.day_block_ratio(num[::24], den[::24], day[::24], 500, np.random.default_rng(1))
    assert ((hi1 - lo1) > (hi - lo)).all()


def _assert_refitted_on_every_row(f: Forecaster, s: pd.Series) -> None:
    """Each lead's kept members equal a fresh fit of its choice on every selected row (full parameters)."""
    from wetwell.forecast.models import Blend

    assert f.calibration["refit_on_window"] is True
    assert f.fit_report["rows_fitted_span"] == f.fit_report["rows_selected"]
    w = s.to_numpy()
    idx = np.arange(len(w))
    t0 = int(s.index[0].value)
    for a, k in enumerate(f.leads):
        reg, e = f.regressors[a], f.calibration["per_lead"][a]
        assert isinstance(reg, Blend) and not reg.trees
        x, y = f.design(w, t0, idx, k), ft.targets(w, idx, k)
        ok = np.isfinite(x).all(axis=1) & np.isfinite(y)
        assert f.fit_report["rows_used_per_lead"][a] == int(ok.sum())
        fresh = Blend(TAUS, f.params, seed=f.seed + k)
        fresh.choose(e["gbt_start"] or "linear", e["weight_gbt"])
        fresh.fit(x[ok], y[ok])
        np.testing.assert_allclose(reg.predict(x[ok][:200]), fresh.predict(x[ok][:200]), rtol=1e-12)
        if e["gbt_start"] == "flat":
            assert reg.gbt.base is not None and not reg.gbt.base.any()


def test_auto_refits_its_choice_on_every_row(s15: pd.Series) -> None:
    """After the choice, each lead's kept members equal a fresh fit of that choice on all selected rows."""
    f = Forecaster("auto", horizon=3, quantiles=TAUS, n_lags=3, calibration_frac=0.3, n_jobs=1).fit(s15)
    assert f.calibration["choice"]["stride"] == 1  # 2,880 rows: below CHOICE_ROWS, nothing thinned
    _assert_refitted_on_every_row(f, s15)


def test_auto_chooses_on_thinned_rows_then_fits_the_choice_on_every_row(s15: pd.Series) -> None:
    """With ``choice_rows`` below the fit rows, the candidates see every k-th row; the kept members all."""
    f = Forecaster(
        "auto", horizon=3, quantiles=TAUS, n_lags=3, calibration_frac=0.3, n_jobs=2, choice_rows=400
    ).fit(s15)
    n = len(s15)
    fit_rows = n - round(0.3 * n) - 3  # before the window and its H-row purge
    stride = -(-fit_rows // 400)
    choice = f.calibration["choice"]
    assert choice["stride"] == stride == 6
    # every 6th row, the latest kept; rows with a missing input (the first day's day lag) drop out
    assert all(fit_rows // stride - 96 // stride - 1 <= r <= 400 for r in choice["rows_per_lead"])
    for e in f.calibration["per_lead"]:  # still the best of its candidates on the window
        choices = e["crps_by_choice_m3h"]
        best = min(choices, key=lambda c: choices[c])
        assert best.endswith(f"/{e['weight_gbt']:g}")
    _assert_refitted_on_every_row(f, s15)
    with pytest.raises(ConfigError, match="choice_rows must be at least"):
        Forecaster("auto", n_lags=3, calibration_frac=0.2, choice_rows=50)
