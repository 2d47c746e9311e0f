"""Truncated GAE against hand-computed values and the 1/(1−γ) limit."""

from __future__ import annotations

import numpy as np

from wetwell.control.ppo.gae import truncated_gae


def _col(*v: float) -> np.ndarray:
    return np.array(v, dtype=np.float64)[:, None]


def test_hand_computed_three_steps():
    # r = (1, 2, 3), V = (0.5, 1.0, 1.5), V(s_3) = 2, γ = 0.9, λ = 0.8
    r, v = _col(1, 2, 3), _col(0.5, 1.0, 1.5)
    nv = _col(1.0, 1.5, 2.0)
    no = np.zeros((3, 1), dtype=bool)
    adv, ret = truncated_gae(r, v, nv, no, no, gamma=0.9, lam=0.8)
    d = [1 + 0.9 * 1.0 - 0.5, 2 + 0.9 * 1.5 - 1.0, 3 + 0.9 * 2.0 - 1.5]  # 1.4, 2.35, 3.3
    a2 = d[2]
    a1 = d[1] + 0.72 * a2
    a0 = d[0] + 0.72 * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-12)
    np.testing.assert_allclose(adv[:, 0], [4.80272, 4.726, 3.3], rtol=1e-12)
    np.testing.assert_allclose(ret, adv + v)


def test_lambda_one_is_the_papers_truncated_return():
    # Paper Eq. 6: Â_t = −V(s_t) + Σ_{k<T−t} γ^k r_{t+k} + γ^{T−t} V(s_T)
    rng = np.random.default_rng(1)
    T, g = 20, 0.99
    r, v = rng.normal(size=(T, 3)), rng.normal(size=(T, 3))
    v_T = rng.normal(size=3)
    nv = np.vstack([v[1:], v_T])
    no = np.zeros((T, 3), dtype=bool)
    adv, _ = truncated_gae(r, v, nv, no, no, gamma=g, lam=1.0)
    for t in range(T):
        expect = -v[t] + sum(g**k * r[t + k] for k in range(T - t)) + g ** (T - t) * v_T
        np.testing.assert_allclose(adv[t], expect, rtol=1e-10)


def test_one_over_one_minus_gamma_limit():
    # Constant reward 1, zero values: the λ=1 advantage at the window start is the truncated
    # geometric sum (1−γ^T)/(1−γ); bootstrapping with the true value 1/(1−γ) gives exactly 1/(1−γ).
    g, T = 0.99, 2000
    r, v = np.ones((T, 1)), np.zeros((T, 1))
    no = np.zeros((T, 1), dtype=bool)
    adv, _ = truncated_gae(r, v, np.zeros((T, 1)), no, no, gamma=g, lam=1.0)
    np.testing.assert_allclose(adv[0, 0], (1 - g**T) / (1 - g), rtol=1e-10)
    assert abs(adv[0, 0] - 1 / (1 - g)) < 1e-6
    nv = np.zeros((T, 1))
    nv[-1] = 1 / (1 - g)
    adv, _ = truncated_gae(r, v, nv, no, no, gamma=g, lam=1.0)
    np.testing.assert_allclose(adv[:, 0], 1 / (1 - g), rtol=1e-10)


def test_termination_stops_bootstrap_and_truncation_keeps_it():
    r, v = _col(1, 1), _col(0, 0)
    nv = _col(5.0, 7.0)  # V of the obs reached by each step
    term = np.array([[True], [False]])
    adv, _ = truncated_gae(r, v, nv, term, term, gamma=0.5, lam=1.0)
    np.testing.assert_allclose(adv[:, 0], [1.0, 1 + 0.5 * 7.0])  # step 0: no V, no carry from step 1
    trunc = np.array([[True], [False]])
    adv, _ = truncated_gae(r, v, nv, np.zeros_like(trunc), trunc, gamma=0.5, lam=1.0)
    np.testing.assert_allclose(adv[:, 0], [1 + 0.5 * 5.0, 1 + 0.5 * 7.0])  # bootstrapped, not carried


def test_columns_are_independent():
    rng = np.random.default_rng(2)
    r, v, nv = rng.normal(size=(6, 4)), rng.normal(size=(6, 4)), rng.normal(size=(6, 4))
    end = rng.random((6, 4)) < 0.3
    adv, _ = truncated_gae(r, v, nv, end, end, 0.9, 0.9)
    for j in range(4):
        aj, _ = truncated_gae(r[:, [j]], v[:, [j]], nv[:, [j]], end[:, [j]], end[:, [j]], 0.9, 0.9)
        np.testing.assert_allclose(adv[:, j], aj[:, 0])
