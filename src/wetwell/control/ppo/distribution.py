"""The Beta action distribution of the PPO policy (paper §3.3.1, DIGEST §6).

One independent Beta(α, β) per pump. The network emits two unbounded numbers per pump,
``z_alpha`` and ``z_beta``; ``α = 1 + softplus(z_alpha)`` and ``β = 1 + softplus(z_beta)`` keep
both above 1, the only region where the density is unimodal and vanishes at the bounds
(the paper's restriction). Training samples actions; evaluation takes the mean α/(α+β).

All functions are pure, vectorised numpy and keep the dtype of their input, so the same
code runs the float64 reference tests and the float32 training loop. Shapes: ``(..., act_dim)``.
The gradients (``*_grad``) are written out by hand because the trainer back-propagates without
an autograd library; ``tests/control/ppo`` checks them against torch and finite differences.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import special

Array = npt.NDArray[np.floating]

# Actions are kept this far inside (0, 1) before taking logs: a float32 Beta sample can round
# to exactly 0 or 1, where log-density is -inf although the density is a valid limit.
ACTION_EPS = 1e-6


def softplus(z: Array) -> Array:
    """log(1 + e^z), computed without overflow for large |z|."""
    # max(z, 0) + log1p(e^-|z|): six times faster than np.logaddexp on small float32 arrays.
    return np.maximum(z, 0.0) + np.log1p(np.exp(-np.abs(z)))


def sigmoid(z: Array) -> Array:
    """1 / (1 + e^-z), the derivative of :func:`softplus`."""
    return (0.5 * (1.0 + np.tanh(0.5 * z))).astype(z.dtype, copy=False)


def beta_params(z: Array) -> tuple[Array, Array]:
    """(α, β) from the network head ``z`` of shape (..., 2·act_dim): first half α, second β."""
    act_dim = z.shape[-1] // 2
    ab = 1.0 + softplus(z)
    return ab[..., :act_dim], ab[..., act_dim:]


def beta_mean(alpha: Array, beta: Array) -> Array:
    """α / (α + β): the deterministic (evaluation) action in [0, 1]."""
    return alpha / (alpha + beta)


def beta_sample(rng: np.random.Generator, alpha: Array, beta: Array) -> Array:
    """One action per entry, drawn from Beta(α, β) with ``rng``; result in [0, 1]."""
    return rng.beta(alpha, beta).astype(alpha.dtype, copy=False)


def _clip_action(action: Array) -> Array:
    return np.clip(action, ACTION_EPS, 1.0 - ACTION_EPS)


def beta_log_prob(action: Array, alpha: Array, beta: Array) -> Array:
    """log density of each action component [-], same shape as the inputs.

    log p = (α-1)·ln x + (β-1)·ln(1-x) − ln B(α, β), with ln B = lnΓ(α) + lnΓ(β) − lnΓ(α+β).
    """
    x = _clip_action(action)
    log_b = special.gammaln(alpha) + special.gammaln(beta) - special.gammaln(alpha + beta)
    return ((alpha - 1.0) * np.log(x) + (beta - 1.0) * np.log1p(-x) - log_b).astype(alpha.dtype, copy=False)


def beta_log_prob_grad(action: Array, alpha: Array, beta: Array) -> tuple[Array, Array]:
    """(∂ log p/∂α, ∂ log p/∂β) = (ln x − ψ(α) + ψ(α+β), ln(1−x) − ψ(β) + ψ(α+β)); ψ = digamma."""
    _, d_alpha, d_beta = beta_log_prob_with_grad(action, alpha, beta)
    return d_alpha, d_beta


def beta_log_prob_with_grad(action: Array, alpha: Array, beta: Array) -> tuple[Array, Array, Array]:
    """:func:`beta_log_prob` and :func:`beta_log_prob_grad` together, sharing the logarithms.

    The arguments of lnΓ and ψ are stacked so each special function is called once.
    """
    x = _clip_action(action)
    log_x, log_1mx = np.log(x), np.log1p(-x)
    args = np.stack([alpha, beta, alpha + beta])
    lg, psi = special.gammaln(args), special.digamma(args)
    log_b = lg[0] + lg[1] - lg[2]
    logp = (alpha - 1.0) * log_x + (beta - 1.0) * log_1mx - log_b
    dt = alpha.dtype
    return (
        logp.astype(dt, copy=False),
        (log_x - psi[0] + psi[2]).astype(dt, copy=False),
        (log_1mx - psi[1] + psi[2]).astype(dt, copy=False),
    )


def beta_entropy(alpha: Array, beta: Array) -> Array:
    """Differential entropy of each component [nats].

    H = ln B(α,β) − (α−1)ψ(α) − (β−1)ψ(β) + (α+β−2)ψ(α+β).
    """
    log_b = special.gammaln(alpha) + special.gammaln(beta) - special.gammaln(alpha + beta)
    h = (
        log_b
        - (alpha - 1.0) * special.digamma(alpha)
        - (beta - 1.0) * special.digamma(beta)
        + (alpha + beta - 2.0) * special.digamma(alpha + beta)
    )
    return h.astype(alpha.dtype, copy=False)


def beta_entropy_grad(alpha: Array, beta: Array) -> tuple[Array, Array]:
    """(∂H/∂α, ∂H/∂β) = (−(α−1)ψ₁(α) + (α+β−2)ψ₁(α+β), −(β−1)ψ₁(β) + (α+β−2)ψ₁(α+β)).

    ψ₁ is the trigamma function, ζ(2, ·) (Hurwitz zeta).
    """
    tri_ab = (alpha + beta - 2.0) * special.zeta(2.0, alpha + beta)
    d_alpha = -(alpha - 1.0) * special.zeta(2.0, alpha) + tri_ab
    d_beta = -(beta - 1.0) * special.zeta(2.0, beta) + tri_ab
    return d_alpha.astype(alpha.dtype, copy=False), d_beta.astype(alpha.dtype, copy=False)
