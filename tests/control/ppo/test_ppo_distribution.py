"""The Beta distribution against scipy.stats.beta and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from wetwell.control.ppo.distribution import (
    beta_entropy,
    beta_entropy_grad,
    beta_log_prob,
    beta_log_prob_grad,
    beta_mean,
    beta_params,
    beta_sample,
    softplus,
)


@pytest.fixture
def params() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(3)
    alpha = 1.0 + rng.exponential(3.0, size=(40, 5))
    beta = 1.0 + rng.exponential(3.0, size=(40, 5))
    x = rng.uniform(0.01, 0.99, size=(40, 5))
    return x, alpha, beta


def test_log_prob_matches_scipy(params):
    x, a, b = params
    np.testing.assert_allclose(beta_log_prob(x, a, b), stats.beta.logpdf(x, a, b), rtol=1e-10, atol=1e-10)


def test_entropy_matches_scipy(params):
    _, a, b = params
    np.testing.assert_allclose(beta_entropy(a, b), stats.beta.entropy(a, b), rtol=1e-9, atol=1e-10)


def test_mean_matches_scipy(params):
    _, a, b = params
    np.testing.assert_allclose(beta_mean(a, b), stats.beta.mean(a, b), rtol=1e-12)


def test_gradients_match_finite_differences(params):
    x, a, b = params
    h = 1e-6
    da, db = beta_log_prob_grad(x, a, b)
    np.testing.assert_allclose(
        da, (beta_log_prob(x, a + h, b) - beta_log_prob(x, a - h, b)) / (2 * h), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        db, (beta_log_prob(x, a, b + h) - beta_log_prob(x, a, b - h)) / (2 * h), rtol=1e-5, atol=1e-6
    )
    ea, eb = beta_entropy_grad(a, b)
    np.testing.assert_allclose(
        ea, (beta_entropy(a + h, b) - beta_entropy(a - h, b)) / (2 * h), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        eb, (beta_entropy(a, b + h) - beta_entropy(a, b - h)) / (2 * h), rtol=1e-5, atol=1e-6
    )


def test_params_stay_above_one_and_softplus_is_stable():
    z = np.array([[-800.0, -3.0, 0.0, 3.0, 800.0, -50.0, 0.0, 1.0, 2.0, 50.0]])
    a, b = beta_params(z)
    assert a.shape == b.shape == (1, 5)
    # > 1 mathematically; softplus(-800) underflows to 0, so the float bound is >= 1
    assert np.all(a >= 1.0) and np.all(b >= 1.0) and np.all(np.isfinite(a))
    assert np.all(a[0, 1:] > 1.0)
    np.testing.assert_allclose(
        softplus(np.array([0.0, 30.0, -30.0])), [np.log(2.0), 30.0, np.exp(-30.0)], rtol=1e-12
    )
    assert softplus(np.zeros(3, dtype=np.float32)).dtype == np.float32


def test_samples_have_the_beta_mean_and_variance():
    rng = np.random.default_rng(0)
    a = np.full((100_000, 1), 2.0)
    b = np.full((100_000, 1), 5.0)
    s = beta_sample(rng, a, b)
    assert 0.0 <= s.min() and s.max() <= 1.0
    assert abs(s.mean() - 2.0 / 7.0) < 0.003
    assert abs(s.var() - stats.beta.var(2.0, 5.0)) < 0.001


def test_log_prob_is_finite_at_the_bounds():
    a = np.array([1.5, 3.0])
    assert np.all(np.isfinite(beta_log_prob(np.array([0.0, 1.0]), a, a)))
