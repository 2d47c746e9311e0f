"""The clipped PPO loss: hand-computed values, and gradients against torch autograd."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import stats
from torch_ref import torch_loss

from wetwell.control.ppo.distribution import beta_log_prob, beta_params, beta_sample, log_actions
from wetwell.control.ppo.loss import Adam, Minibatch, clipped_surrogate, ppo_loss_and_grad
from wetwell.control.ppo.network import ForwardCache, NetLayout, forward

RATIOS = np.array([0.5, 1.0, 1.5, 0.7, 1.3])
ADVS = np.array([1.0, 1.0, 1.0, -1.0, -1.0])


def test_clipped_surrogate_by_hand():
    # min(ρA, clip(ρ,0.8,1.2)A): 0.5, 1.0, 1.2 (clipped), −0.8 (clipped), −1.3
    np.testing.assert_allclose(clipped_surrogate(RATIOS, ADVS, 0.2), [0.5, 1.0, 1.2, -0.8, -1.3])


def test_full_loss_on_a_constructed_batch():
    # Zero weights: every Beta is (1+ln2, 1+ln2) and V = 0, so the loss is known by hand.
    lay = NetLayout(obs_dim=3, act_dim=2, hidden=(4, 4))
    flat = np.zeros(lay.size)
    grad = np.zeros(lay.size)
    actions = np.array([[0.2, 0.7], [0.5, 0.5], [0.9, 0.1], [0.3, 0.3], [0.6, 0.8]])
    ab = 1.0 + np.log(2.0)
    logp_new = stats.beta.logpdf(actions, ab, ab).sum(axis=1)
    returns = np.array([1.0, 2.0, 0.0, 0.0, 1.0])
    mb = Minibatch(np.ones((5, 3)), actions, logp_new - np.log(RATIOS), ADVS, returns)
    s = ppo_loss_and_grad(lay, lay.views(flat), mb, clip=0.2, vf_coef=0.5, ent_coef=0.0, grad=lay.views(grad))
    assert s.policy_loss == pytest.approx(-0.12, abs=1e-12)  # −(0.5 + 1 + 1.2 − 0.8 − 1.3)/5
    assert s.value_loss == pytest.approx(1.2, abs=1e-12)  # (1 + 4 + 0 + 0 + 1)/5
    assert s.loss == pytest.approx(-0.12 + 0.5 * 1.2, abs=1e-12)
    assert s.clip_frac == pytest.approx(0.8)  # |ρ−1| > 0.2 for all but ρ = 1


@pytest.mark.parametrize(
    ("ent_coef", "hidden", "hidden_vf", "activation"),
    [
        (0.0, (16, 8), None, "relu"),
        (0.01, (16, 8), None, "relu"),
        (0.0, (8,), None, "relu"),
        (0.01, (8, 6, 4), None, "relu"),
        (0.01, (16, 8), None, "tanh"),  # tanh on the units only: the ones columns stay 1
        (0.01, (16, 8), (5, 11), "relu"),  # a value network of its own widths
        (0.0, (6, 4, 3), (9, 2, 7), "tanh"),
    ],
)
def test_gradient_matches_torch_autograd(ent_coef, hidden, hidden_vf, activation):
    rng = np.random.default_rng(0)
    lay = NetLayout(obs_dim=12, act_dim=3, hidden=hidden, hidden_vf=hidden_vf, activation=activation)
    flat = lay.init(rng, np.float64) + rng.normal(0, 0.2, lay.size)
    obs = rng.normal(size=(64, 12))
    z, _, _ = forward(lay, lay.views(flat), obs)
    a, b = beta_params(z)
    act = beta_sample(rng, a, b)
    logp_old = beta_log_prob(act, a, b).sum(axis=1) + rng.normal(0, 0.4, 64)  # many clipped ratios
    mb = Minibatch(obs, act, logp_old, rng.normal(size=64), rng.normal(size=64))
    grad = np.zeros(lay.size)
    s = ppo_loss_and_grad(lay, lay.views(flat), mb, 0.2, 0.7, ent_coef, lay.views(grad))
    pt = torch.tensor(flat, requires_grad=True)
    loss = torch_loss(lay, pt, mb, 0.2, 0.7, ent_coef)
    loss.backward()
    assert s.clip_frac > 0.2
    assert s.loss == pytest.approx(loss.item(), rel=1e-10)
    np.testing.assert_allclose(grad, pt.grad.numpy(), rtol=1e-7, atol=1e-10)


def test_adam_matches_torch():
    rng = np.random.default_rng(5)
    p = rng.normal(size=50)
    pt = torch.tensor(p.copy(), requires_grad=True)
    opt = torch.optim.Adam([pt], lr=1e-2)
    adam = Adam(50, np.float64)
    for _ in range(5):
        g = rng.normal(size=50)
        adam.step(p, g, 1e-2)
        pt.grad = torch.tensor(g)
        opt.step()
    np.testing.assert_allclose(p, pt.detach().numpy(), rtol=1e-6, atol=1e-9)


def test_float32_training_step_matches_float64_autograd():
    # The trainer's arithmetic (float32, series lnΓ/ψ, reused buffers, precomputed action logs)
    # against torch autograd in float64 on the same numbers: equal up to float32 rounding.
    rng = np.random.default_rng(2)
    lay = NetLayout(obs_dim=20, act_dim=4, hidden=(32, 32))
    flat = lay.init(rng, np.float64) + rng.normal(0, 0.1, lay.size)
    obs = rng.normal(size=(128, 20))
    z, _, _ = forward(lay, lay.views(flat), obs)
    a, b = beta_params(z)
    act = beta_sample(rng, a, b)
    logp_old = beta_log_prob(act, a, b).sum(axis=1) + rng.normal(0, 0.3, 128)
    mb64 = Minibatch(obs, act, logp_old, rng.normal(size=128), rng.normal(size=128))
    f32 = [x.astype(np.float32) for x in (obs, act, logp_old, mb64.advantages, mb64.returns)]
    mb32 = Minibatch(*f32, log_actions(f32[1]))
    flat32 = flat.astype(np.float32)
    grad32 = np.zeros_like(flat32)
    cache = ForwardCache(lay, 128, np.float32)
    for _ in range(2):  # the second call reuses (and overwrites) the cache: same result
        grad32[:] = 0.0
        s = ppo_loss_and_grad(lay, lay.views(flat32), mb32, 0.2, 1.0, 0.0, lay.views(grad32), cache)
    pt = torch.tensor(flat32.astype(np.float64), requires_grad=True)
    mb_ref = Minibatch(*(x.astype(np.float64) for x in f32))
    loss = torch_loss(lay, pt, mb_ref, 0.2, 1.0, 0.0)
    loss.backward()
    ref = pt.grad.numpy()
    assert grad32.dtype == np.float32
    assert s.loss == pytest.approx(loss.item(), rel=1e-4, abs=1e-5)
    assert np.max(np.abs(grad32 - ref)) < 1e-4 * np.max(np.abs(ref))
