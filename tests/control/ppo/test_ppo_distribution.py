"""The Beta distribution against scipy.stats.beta and finite differences."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special, stats

from wetwell.control.ppo.distribution import (
    beta_entropy,
    beta_entropy_grad,
    beta_log_prob,
    beta_log_prob_grad,
    beta_log_prob_with_grad,
    beta_mean,
    beta_params,
    beta_sample,
    head_log_prob,
    lgamma_digamma,
    log_actions,
    sigmoid,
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


def test_float32_lgamma_digamma_series_against_scipy():
    # The float32 path is the shifted Stirling series, not scipy: check it against float64 scipy
    # over the range the Beta parameters take (α, β > 1, α+β > 2) and beyond.
    x = np.concatenate(
        [np.linspace(1e-3, 1.0, 2001), np.linspace(1.0, 10.0, 9001), np.geomspace(10.0, 1e5, 2001)]
    )
    x32 = x.astype(np.float32)
    lg, psi = lgamma_digamma(x32)
    assert lg.dtype == psi.dtype == np.float32
    ref_lg, ref_psi = special.gammaln(x32.astype(np.float64)), special.digamma(x32.astype(np.float64))
    small = x32 <= 10.0
    assert np.max(np.abs(lg[small] - ref_lg[small])) < 5e-6  # ≈ 4 float32 ulps of lnΓ(10)
    assert np.max(np.abs(lg - ref_lg) / np.maximum(1.0, np.abs(ref_lg))) < 2e-6  # ~20 float32 ulps
    assert np.max(np.abs(psi - ref_psi) / np.maximum(1.0, np.abs(ref_psi))) < 1e-6
    # float64 is scipy itself
    lg64, psi64 = lgamma_digamma(x)
    np.testing.assert_array_equal(lg64, special.gammaln(x))
    np.testing.assert_array_equal(psi64, special.digamma(x))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_fused_head_log_prob_equals_the_separate_functions(dtype):
    rng = np.random.default_rng(4)
    z = rng.normal(0.0, 2.0, size=(300, 10)).astype(dtype)
    z[0] = [-40.0, 40.0, 0.0, -1.0, 1.0, 25.0, -25.0, 3.0, -3.0, 0.5]  # saturated heads
    a, b = beta_params(z)
    x = beta_sample(rng, a, b)
    logp, dlogp_dz, ab = head_log_prob(z, x, log_actions(x))
    ref_logp, d_a, d_b = beta_log_prob_with_grad(x, a, b)
    ref_dz = np.concatenate([d_a, d_b], axis=1) * sigmoid(z)  # chain rule dα/dz = sigmoid(z)
    tol = {np.float64: 1e-12, np.float32: 2e-5}[dtype]
    assert logp.dtype == dlogp_dz.dtype == dtype
    np.testing.assert_allclose(logp, ref_logp.sum(axis=1), rtol=tol, atol=tol * 10)
    np.testing.assert_allclose(dlogp_dz, ref_dz, rtol=tol, atol=tol)
    np.testing.assert_array_equal(ab, np.concatenate([a, b], axis=1))
    # and against scipy's density in float64
    if dtype == np.float64:
        np.testing.assert_allclose(
            logp, stats.beta.logpdf(np.clip(x, 1e-6, 1 - 1e-6), a, b).sum(axis=1), rtol=1e-10
        )
