"""The fused two-network layout: views, initialisation, the policy-only forward pass."""

from __future__ import annotations

import numpy as np

from wetwell.control.ppo.network import ForwardCache, NetLayout, forward, policy_forward


def test_size_and_views_write_through():
    lay = NetLayout(obs_dim=72, act_dim=5, hidden=(64, 64))
    # policy 72·64+64 + 64·64+64 + 64·10+10, value 72·64+64 + 64·64+64 + 64+1
    assert lay.size == (72 * 64 + 64 + 64 * 64 + 64 + 64 * 10 + 10) + (72 * 64 + 64 + 64 * 64 + 64 + 65)
    flat = np.zeros(lay.size)
    lay.views(flat)["vf_out_b"][0] = 3.0
    assert flat[-1] == 3.0


def test_init_is_orthogonal_with_the_stated_gains():
    lay = NetLayout(obs_dim=72, act_dim=5)
    p = lay.views(lay.init(np.random.default_rng(0), np.float64))
    w1 = p["pi_w1"]
    np.testing.assert_allclose(w1.T @ w1, 2.0 * np.eye(64), atol=1e-10)  # gain √2
    assert np.abs(p["pi_out_w"]).max() < 0.02 and np.all(p["b0"] == 0)


def test_policy_forward_equals_the_fused_forward():
    rng = np.random.default_rng(1)
    lay = NetLayout(obs_dim=9, act_dim=2, hidden=(8, 8, 8))
    flat = lay.init(rng, np.float64) + rng.normal(0, 0.1, lay.size)
    x = rng.normal(size=(7, 9))
    z, v, _ = forward(lay, lay.views(flat), x)
    np.testing.assert_allclose(policy_forward(lay.policy_weights(flat), x), z, rtol=1e-12)
    # The value network is separate: perturbing it leaves the policy output unchanged.
    flat2 = flat.copy()
    lay.views(flat2)["vf_w1"][:] += 1.0
    z2, v2, _ = forward(lay, lay.views(flat2), x)
    np.testing.assert_array_equal(z, z2)
    assert not np.allclose(v, v2)


def test_reused_cache_gives_the_fresh_result_and_ones_columns_hold():
    rng = np.random.default_rng(3)
    lay = NetLayout(obs_dim=6, act_dim=2, hidden=(5, 4))
    p = lay.views(lay.init(rng, np.float64) + rng.normal(0, 0.3, lay.size))
    cache = ForwardCache(lay, 9, np.float64)
    for _ in range(3):  # different inputs through the same buffers
        x = rng.normal(size=(9, 6))
        z, v, c = forward(lay, p, x, cache)
        z_new, v_new, _ = forward(lay, p, x)
        assert c is cache
        np.testing.assert_array_equal(z, z_new)
        np.testing.assert_array_equal(v, v_new)
        for h, w in zip(c.h, lay.hidden, strict=True):
            assert np.all(h[:, w] == 1.0) and np.all(h[:, -1] == 1.0)
    # the bias-augmented views are [w; b] of the named ones
    np.testing.assert_array_equal(p["pi_l1"][:-1], p["pi_w1"])
    np.testing.assert_array_equal(p["pi_l1"][-1], p["pi_b1"])
    np.testing.assert_array_equal(p["l0"][-1], p["b0"])
    np.testing.assert_array_equal(p["vf_out"][:-1], p["vf_out_w"])
