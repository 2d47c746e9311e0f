"""Tracked calibration: the update identity, calibration under a shift, batch = one-issue path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.stats import norm

from tests.forecast.conftest import intake
from wetwell.errors import ConfigError
from wetwell.forecast import conformal
from wetwell.forecast import features as ft
from wetwell.forecast import metrics as mt
from wetwell.forecast.forecaster import Forecaster, load_forecaster

TAUS = np.array([0.05, 0.25, 0.5, 0.75, 0.95])


def _shifted_normal(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Quantiles of N(0, 1) forecast throughout; observations N(0, 1), then N(1.5, 2²) (a wet season)."""
    y = rng.normal(0.0, 1.0, n)
    y[n // 3 :] = rng.normal(1.5, 2.0, n - n // 3)
    q = np.broadcast_to(norm.ppf(TAUS), (n, 1, TAUS.size)).copy()
    return y[:, None], q


def test_share_below_equals_tau_less_the_shift_moved_over_eta_n() -> None:
    """Summing θ ← θ + η(τ − 1{y < q}) over N updates: share below = τ − Δθ / (η N), exactly."""
    rng = np.random.default_rng(0)
    n, lead = 5000, 3
    y, q = _shifted_normal(n, rng)
    idx = np.arange(n, dtype=np.int64)
    theta0 = np.zeros((1, TAUS.size))
    eta = np.array([0.05])
    issued, theta = conformal.track_offsets(q, y, idx, [lead], TAUS, theta0, eta)
    # Forecasts issued at rows < n - lead were observed before the last issue (row n - 1).
    seen = n - lead
    share = (y[:seen, 0, None] < issued[:seen, 0, :]).mean(axis=0)
    np.testing.assert_allclose(share, TAUS - (theta[0] - theta0[0]) / (eta[0] * seen), atol=1e-12)
    # Row 0's forecast is observed at row `lead`: rows before it are unshifted, row `lead` has one step.
    m = lead + 1
    first = conformal.track_offsets(q[:m], y[:m], idx[:m], [lead], TAUS, theta0, eta)[0]
    np.testing.assert_allclose(first[:lead, 0], q[:lead, 0])
    step = eta[0] * (TAUS - (y[0, 0] < q[0, 0]))
    np.testing.assert_allclose(first[lead, 0], q[lead, 0] + step)


def test_tracking_calibrates_after_a_change_a_fixed_shift_does_not() -> None:
    rng = np.random.default_rng(1)
    n = 20000
    y, q = _shifted_normal(n, rng)
    idx = np.arange(n, dtype=np.int64)
    fixed = mt.calibration_deviation(y[:, 0], q[:, 0, :], TAUS)
    issued, _ = conformal.track_offsets(q, y, idx, [1], TAUS, np.zeros((1, 5)), np.array([0.05]))
    tracked = mt.calibration_deviation(y[:, 0], issued[:, 0, :], TAUS)
    assert np.abs(fixed).max() > 0.15  # the N(0, 1) quantiles after the change: ~ 20 points off
    assert np.abs(tracked).max() < 0.005
    # ... and in the changed regime alone, once the shift has moved there
    late = mt.calibration_deviation(y[n // 2 :, 0], issued[n // 2 :, 0, :], TAUS)
    assert np.abs(late).max() < 0.01


def test_a_large_step_that_crosses_the_quantiles_stays_bounded_and_calibrated() -> None:
    """Each shift is scored on its own quantile, not on the sorted slot of its τ.

    A step of one unit on N(0, 1) quantiles makes tracked quantiles cross. Scored on the sorted
    slot (the code before), the shifts of q0.25 and q0.75 ran to ±1,200 in 5,000 updates;
    scored on their own quantile, each is a quantile tracker of its own and stays near the
    N(0, 1) quantiles, and the one-issue path gives the same quantiles.
    """
    rng = np.random.default_rng(0)
    n, lead, eta = 5000, 1, np.array([1.0])
    y = rng.normal(0.0, 1.0, n)[:, None]
    q = np.broadcast_to(norm.ppf(TAUS), (n, 1, TAUS.size)).copy()
    idx = np.arange(n, dtype=np.int64)
    issued, theta = conformal.track_offsets(q, y, idx, [lead], TAUS, np.zeros((1, TAUS.size)), eta)
    assert np.abs(theta).max() < 3.0
    assert np.abs(issued).max() < 6.0
    share = (y[: n - lead, 0, None] < issued[: n - lead, 0, :]).mean(axis=0)
    np.testing.assert_allclose(share, TAUS, atol=0.01)
    step_ns = 60 * 10**9
    tracker = conformal.OnlineTracker(TAUS, np.array([lead]), np.zeros((1, TAUS.size)), eta, step_ns)
    # the series the one-issue path reads: the target of the forecast issued at row j is row j + lead
    w = np.concatenate([np.full(lead, np.nan), y[:, 0]])
    w[0] = 0.0  # a valid issue-time value at row 0 (every forecast is scored, as in the batch)
    one = np.stack([tracker.issue(q[j], w[: j + 1], j * step_ns) for j in range(n)])
    np.testing.assert_allclose(one, issued, atol=1e-9)


@pytest.fixture(scope="module")
def fitted() -> tuple[Forecaster, pd.Series]:
    s = intake(12, step_s=900.0, seed=5)
    s.iloc[300:312] = np.nan  # a 3-h meter outage in the fitted stretch
    rows = np.zeros(len(s), dtype=bool)
    rows[: int(0.6 * len(s))] = True
    f = Forecaster(
        "gbt",
        horizon=4,
        quantiles=tuple(TAUS),
        n_lags=3,
        params={"min_data_in_leaf": 20, "n_estimators": 30},
        n_jobs=1,
        calibration_frac=0.3,
        adapt_rate=0.1,
    ).fit(s, rows)
    return f, s


def test_predict_one_in_order_equals_the_batch_path(
    fitted: tuple[Forecaster, pd.Series], tmp_path: Path
) -> None:
    f, s = fitted
    assert f.adapt_step_m3h.shape == (4,) and (f.adapt_step_m3h > 0).all()
    assert f.calibration["adapt"]["rate"] == 0.1
    start, stop = int(0.6 * len(s)), len(s) - 4
    rows = np.zeros(len(s), dtype=bool)
    rows[start:stop] = True
    _, batch, _ = f.predict_array(s, rows, impute=True)
    fixed = f.predict_array(s, rows, impute=True, adapt=False)[1]
    assert not np.allclose(batch, fixed)  # the shifts moved
    g = load_forecaster(Path(f.save(tmp_path)).parent)
    w = s.to_numpy()
    need = g.history_steps
    one = np.stack([g.predict_one(w[i - need + 1 : i + 1], s.index[i]).T for i in range(start, stop)])
    np.testing.assert_allclose(one, batch, rtol=1e-9, atol=1e-6)
    # tracked quantiles stay sorted; a replay (clock back) keeps the shifts and does not fail
    assert (np.diff(one, axis=2) >= 0).all()
    again = g.predict_one(w[start - need + 1 : start + 1], s.index[start])
    assert again.shape == (5, 4)
    # a missing issue-time value: served from the value before it, not scored later
    h = w[stop - need + 1 : stop + 1].copy()
    h[-1] = np.nan
    assert g._tracker is not None
    pending = g._tracker.pending
    assert np.isfinite(g.predict_one(h, s.index[stop])).all()
    assert g._tracker.pending <= pending


def test_tracked_calibration_out_of_sample_beats_the_fixed_shift(
    fitted: tuple[Forecaster, pd.Series],
) -> None:
    """On a day after a doubling of the meter noise, tracking keeps the quantiles nearer their shares."""
    f, s = fitted
    n = len(s)
    noisy = s.copy()
    tail = np.arange(n) >= int(0.6 * n)
    noisy[tail] = s[tail] * np.random.default_rng(2).lognormal(0.0, 0.15, int(tail.sum()))
    rows = np.zeros(n, dtype=bool)
    rows[int(0.6 * n) : n - 4] = True
    idx = np.flatnonzero(rows)
    w = noisy.to_numpy()
    worst = {}
    for adapt in (False, True):
        _, q, _ = f.predict_array(noisy, rows, adapt=adapt)
        dev = []
        for a, k in enumerate(f.leads):
            y = ft.targets(w, idx, k)
            ok = np.isfinite(y) & np.isfinite(q[:, a, :]).all(axis=1)
            dev.append(np.abs(mt.calibration_deviation(y[ok], q[ok, a, :], f.quantiles)).max())
        worst[adapt] = max(dev)
    assert worst[False] > 0.1
    assert worst[True] < worst[False] / 2


def test_adapt_needs_a_calibration_window() -> None:
    with pytest.raises(ConfigError, match="calibration_frac"):
        Forecaster("gbt", adapt_rate=0.1)
    with pytest.raises(ConfigError, match="adapt_rate"):
        Forecaster("gbt", calibration_frac=0.2, adapt_rate=2.0)
