"""The PPO objective on a minibatch and its gradient (Schulman et al. 2017, DIGEST §6).

    L = −mean(min(ρ·Â, clip(ρ, 1−ε, 1+ε)·Â)) + c_vf·mean((V − R)²) − c_ent·mean(H)

with ρ = exp(log π(a|s) − log π_old(a|s)), Â the (normalised) advantage, R the value target
and H the entropy of the Beta policy. The policy and value networks are separate, so
``vf_coef`` only rescales the value network's gradient (which Adam largely undoes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wetwell.control.ppo.distribution import (
    beta_entropy,
    beta_entropy_grad,
    beta_log_prob_with_grad,
    beta_params,
    sigmoid,
)
from wetwell.control.ppo.network import NetLayout, backward, forward

Array = npt.NDArray[np.floating]


@dataclass(frozen=True)
class Minibatch:
    """Transitions for one gradient step; n rows.

    obs (n, obs_dim) normalised observations as the network saw them; actions (n, act_dim)
    in [0, 1]; logp_old (n,) log-density of the action under the rollout policy [nats];
    advantages (n,); returns (n,) value targets [scaled reward units].
    """

    obs: Array
    actions: Array
    logp_old: Array
    advantages: Array
    returns: Array


@dataclass(frozen=True)
class LossStats:
    """Diagnostics of one gradient step (floats)."""

    loss: float
    policy_loss: float
    value_loss: float
    entropy: float
    approx_kl: float
    clip_frac: float


def clipped_surrogate(ratio: Array, advantages: Array, clip: float) -> Array:
    """Per-sample PPO objective min(ρ·Â, clip(ρ, 1−ε, 1+ε)·Â) — to be maximised."""
    return np.minimum(ratio * advantages, np.clip(ratio, 1.0 - clip, 1.0 + clip) * advantages)


def ppo_loss_and_grad(
    layout: NetLayout,
    params: Mapping[str, Array],
    batch: Minibatch,
    clip: float,
    vf_coef: float,
    ent_coef: float,
    grad: Mapping[str, Array],
) -> LossStats:
    """The PPO loss of ``batch``; writes ∂L/∂params into ``grad``.

    ``params`` and ``grad`` are :meth:`NetLayout.views` of the flat parameter and gradient vectors.
    """
    n = batch.obs.shape[0]
    dtype = params["w0"].dtype
    z, v, cache = forward(layout, params, batch.obs)
    alpha, beta = beta_params(z)
    logp_each, dl_alpha, dl_beta = beta_log_prob_with_grad(batch.actions, alpha, beta)
    logp = logp_each.sum(axis=1)
    log_ratio = logp - batch.logp_old
    ratio = np.exp(log_ratio)
    adv = batch.advantages
    unclipped = ratio * adv
    clipped = np.clip(ratio, 1.0 - clip, 1.0 + clip) * adv
    v_err = v - batch.returns

    # ∂(−mean min(ρÂ, clip(ρ)Â))/∂logp: ρÂ/n where the unclipped term is the minimum (inside the
    # clip range both terms coincide), 0 where the clipped constant wins.
    d_logp = ((-1.0 / n) * unclipped * (unclipped <= clipped)).astype(dtype, copy=False)
    d_alpha = d_logp[:, None] * dl_alpha
    d_beta = d_logp[:, None] * dl_beta
    if ent_coef != 0.0:
        entropy_each = beta_entropy(alpha, beta)
        de_alpha, de_beta = beta_entropy_grad(alpha, beta)
        d_alpha -= (ent_coef / n) * de_alpha
        d_beta -= (ent_coef / n) * de_beta
        entropy = float(entropy_each.sum(axis=1).mean())
    else:
        entropy = float("nan")  # not needed for the gradient; computed on demand by the trainer
    dz = np.concatenate([d_alpha, d_beta], axis=1) * sigmoid(z)  # dα/dz = sigmoid(z)
    dv = ((2.0 * vf_coef / n) * v_err).astype(dtype, copy=False)
    backward(layout, params, cache, dz, dv, grad)

    policy_loss = -float(np.minimum(unclipped, clipped).mean())
    value_loss = float(np.mean(v_err**2))
    ent_term = 0.0 if ent_coef == 0.0 else ent_coef * entropy
    return LossStats(
        loss=policy_loss + vf_coef * value_loss - ent_term,
        policy_loss=policy_loss,
        value_loss=value_loss,
        entropy=entropy,
        approx_kl=float(np.mean(ratio - 1.0 - log_ratio)),
        clip_frac=float(np.mean(np.abs(ratio - 1.0) > clip)),
    )


class Adam:
    """Adam (Kingma & Ba 2015) on one flat parameter vector, in place.

    State (``m``, ``v``, ``t``) is plain arrays and an int so a checkpoint restores it exactly.
    """

    def __init__(
        self, size: int, dtype: npt.DTypeLike, beta1: float = 0.9, beta2: float = 0.999, eps: float = 1e-8
    ):
        self.beta1, self.beta2, self.eps = beta1, beta2, eps
        self.m = np.zeros(size, dtype=dtype)
        self.v = np.zeros(size, dtype=dtype)
        self.t = 0
        self._tmp = np.zeros(size, dtype=dtype)

    def step(self, params: Array, grad: Array, lr: float) -> None:
        self.t += 1
        b1, b2 = self.beta1, self.beta2
        self.m *= b1
        self.m += (1.0 - b1) * grad
        self.v *= b2
        np.multiply(grad, grad, out=self._tmp)
        self._tmp *= 1.0 - b2
        self.v += self._tmp
        # p −= lr · m̂ / (√v̂ + ε) with m̂ = m/(1−β₁ᵗ), v̂ = v/(1−β₂ᵗ) (Algorithm 1 of the paper)
        np.sqrt(self.v, out=self._tmp)
        self._tmp *= 1.0 / np.sqrt(1.0 - b2**self.t)
        self._tmp += self.eps
        np.divide(self.m, self._tmp, out=self._tmp)
        self._tmp *= lr / (1.0 - b1**self.t)
        params -= self._tmp
