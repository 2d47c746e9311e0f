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

from wetwell.control.ppo.distribution import beta_entropy, beta_entropy_grad, head_log_prob, sigmoid
from wetwell.control.ppo.network import ForwardCache, NetLayout, backward, forward

Array = npt.NDArray[np.floating]


@dataclass(frozen=True)
class Minibatch:
    """Transitions for one gradient step; n rows.

    obs (n, obs_dim) normalised observations as the network saw them; actions (n, act_dim)
    in [0, 1]; logp_old (n,) log-density of the action under the rollout policy [nats];
    advantages (n,); returns (n,) value targets [scaled reward units]; log_actions (n, 2·act_dim)
    optionally :func:`~wetwell.control.ppo.distribution.log_actions` of ``actions``, computed
    once per batch by the trainer (derived from ``actions`` when None).
    """

    obs: Array
    actions: Array
    logp_old: Array
    advantages: Array
    returns: Array
    log_actions: Array | None = None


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
    cache: ForwardCache | None = None,
) -> LossStats:
    """The PPO loss of ``batch``; writes ∂L/∂params into ``grad``.

    ``params`` and ``grad`` are :meth:`NetLayout.views` of the flat parameter and gradient
    vectors; ``cache`` (optional) is a :class:`ForwardCache` of the batch's size, reused across
    calls so the network's buffers are allocated once.
    """
    n = batch.obs.shape[0]
    dtype = params["w0"].dtype
    z, v, cache = forward(layout, params, batch.obs, cache)
    logp, dlogp_dz, ab = head_log_prob(z, batch.actions, batch.log_actions)
    log_ratio = np.subtract(logp, batch.logp_old, out=logp)
    ratio = np.exp(log_ratio)
    adv = batch.advantages
    unclipped = ratio * adv
    clipped = np.minimum(ratio, 1.0 + clip)  # clip(ρ, 1−ε, 1+ε), without np.clip's wrapper cost
    np.maximum(clipped, 1.0 - clip, out=clipped)
    clipped *= adv
    v_err = v - batch.returns

    # ∂(−mean min(ρÂ, clip(ρ)Â))/∂logp: −ρÂ/n where the unclipped term is the minimum (inside
    # the clip range both terms coincide), 0 where the clipped constant wins.
    d_logp = np.multiply(unclipped, unclipped <= clipped)
    d_logp *= -1.0 / n
    dz = dlogp_dz
    np.multiply(dz.T, d_logp, out=dz.T)  # along rows of n: head_log_prob's layout
    if ent_coef != 0.0:
        a = layout.act_dim
        alpha, beta = ab[:, :a], ab[:, a:]
        entropy_each = beta_entropy(alpha, beta)
        de_alpha, de_beta = beta_entropy_grad(alpha, beta)
        sig = sigmoid(z)  # dα/dz
        dz[:, :a] -= (ent_coef / n) * de_alpha * sig[:, :a]
        dz[:, a:] -= (ent_coef / n) * de_beta * sig[:, a:]
        entropy = float(entropy_each.sum(axis=1).mean())
    else:
        entropy = float("nan")  # not needed for the gradient; computed on demand by the trainer
    dv = np.multiply(v_err, np.asarray(2.0 * vf_coef / n, dtype=dtype))
    backward(layout, params, cache, dz, dv, grad)

    # Diagnostics: sums rather than np.mean (whose Python wrapper costs more than the sum here).
    policy_loss = -float(np.minimum(unclipped, clipped, out=clipped).sum()) / n
    value_loss = float(np.dot(v_err, v_err)) / n
    ratio -= 1.0
    clip_frac = float(np.count_nonzero(np.abs(ratio) > clip)) / n
    ratio -= log_ratio  # ρ − 1 − log ρ ≥ 0, the usual estimator of KL(old ‖ new)
    ent_term = 0.0 if ent_coef == 0.0 else ent_coef * entropy
    return LossStats(
        loss=policy_loss + vf_coef * value_loss - ent_term,
        policy_loss=policy_loss,
        value_loss=value_loss,
        entropy=entropy,
        approx_kl=float(ratio.sum()) / n,
        clip_frac=clip_frac,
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
        b1, b2, tmp = self.beta1, self.beta2, self._tmp
        np.multiply(grad, 1.0 - b1, out=tmp)
        self.m *= b1
        self.m += tmp
        np.multiply(grad, grad, out=tmp)
        tmp *= 1.0 - b2
        self.v *= b2
        self.v += tmp
        # p −= lr · m̂ / (√v̂ + ε) with m̂ = m/(1−β₁ᵗ), v̂ = v/(1−β₂ᵗ) (Algorithm 1 of the paper),
        # written as p −= (lr·√(1−β₂ᵗ)/(1−β₁ᵗ)) · m / (√v + ε·√(1−β₂ᵗ)): one pass fewer.
        c2 = float(np.sqrt(1.0 - b2**self.t))
        np.sqrt(self.v, out=tmp)
        tmp += self.eps * c2
        np.divide(self.m, tmp, out=tmp)
        tmp *= lr * c2 / (1.0 - b1**self.t)
        params -= tmp
