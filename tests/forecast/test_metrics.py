"""Scores against closed forms: CRPS of a normal, pinball by hand, calibration of true quantiles."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from wetwell.forecast import metrics as mt


def test_pinball_by_hand() -> None:
    y = np.array([10.0, 10.0])
    q = np.array([[8.0, 12.0], [8.0, 12.0]])
    loss = mt.pinball(y, q, [0.1, 0.9])
    # y above q0.1 by 2 -> 0.1*2; y below q0.9 by 2 -> (1-0.9)*2
    np.testing.assert_allclose(loss, [[0.2, 0.2], [0.2, 0.2]])


def test_crps_approximation_matches_normal_closed_form() -> None:
    """CRPS(N(μ, σ²), y) = σ [z(2Φ(z) − 1) + 2φ(z) − 1/√π] (Gneiting & Raftery 2007)."""
    rng = np.random.default_rng(0)
    sigma = 300.0
    y = rng.normal(0.0, sigma, 20000)
    taus = np.arange(1, 100) / 100
    q = np.tile(norm.ppf(taus) * sigma, (y.size, 1))
    z = y / sigma
    exact = np.mean(sigma * (z * (2 * norm.cdf(z) - 1) + 2 * norm.pdf(z) - 1 / np.sqrt(np.pi)))
    assert mt.crps_quantiles(y, q, taus) == pytest.approx(exact, rel=0.02)


def test_point_forecast_crps_is_its_absolute_error() -> None:
    taus = [0.05, 0.1, 0.25, 0.5, 0.75, 0.9, 0.95]
    y = np.array([3.0, -2.0, 7.5])
    point = np.array([1.0, 1.0, 1.0])
    q = np.repeat(point[:, None], len(taus), axis=1)
    assert mt.crps_quantiles(y, q, taus) == pytest.approx(mt.mae(y, point))


def test_true_quantiles_are_calibrated_and_width_is_2z_sigma() -> None:
    rng = np.random.default_rng(1)
    taus = [0.05, 0.25, 0.5, 0.75, 0.95]
    y = rng.normal(100.0, 20.0, 50000)
    q = np.tile(100.0 + 20.0 * norm.ppf(taus), (y.size, 1))
    dev = mt.calibration_deviation(y, q, taus)
    assert np.abs(dev).max() < 0.01
    biased = mt.calibration_deviation(y, q + 20.0, taus)  # quantiles too high -> too many below
    assert (biased > 0.04).all()
    width = mt.sharpness(q, taus)
    assert width[0.9] == pytest.approx(2 * 1.6448536 * 20.0, rel=1e-6)
    assert width[0.5] == pytest.approx(2 * 0.6744898 * 20.0, rel=1e-6)


def test_rearrange_uncrosses() -> None:
    q = np.array([[3.0, 1.0, 2.0]])
    np.testing.assert_array_equal(mt.rearrange(q), [[1.0, 2.0, 3.0]])
