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

from typing import Any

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


# ½·ln(2π) and the Stirling-series coefficients B_2k / (2k(2k−1)) of lnΓ and B_2k / (2k) of ψ,
# k = 1…4 (Abramowitz & Stegun 6.1.40 and 6.3.18).
_HALF_LOG_2PI = 0.5 * float(np.log(2.0 * np.pi))
_LGAMMA_SERIES = (1.0 / 12.0, -1.0 / 360.0, 1.0 / 1260.0, -1.0 / 1680.0)
_DIGAMMA_SERIES = (1.0 / 12.0, -1.0 / 120.0, 1.0 / 252.0, -1.0 / 240.0)


def lgamma_digamma(x: Array) -> tuple[Array, Array]:
    """(lnΓ(x), ψ(x)) for x > 0, elementwise, in the dtype of ``x``.

    float64 goes to scipy (the reference). float32 — the training loop — uses the recurrence
    Γ(x) = Γ(x+3) / (x(x+1)(x+2)), ψ(x) = ψ(x+3) − 1/x − 1/(x+1) − 1/(x+2) and four terms of
    the Stirling series at y = x + 3 ≥ 3, whose truncation error (< 1/(1188·y⁹) ≈ 5e-8) is below
    float32 rounding: ~35 in-place array operations instead of scipy's scalar loops, half the
    time on the update's (250, 15) arrays. Against float64 scipy: absolute error < 5e-6 for
    x ≤ 10 (a few float32 ulps of lnΓ(10)), relative < 2e-6 beyond
    (tests/control/ppo/test_ppo_distribution.py).
    """
    if x.dtype != np.float32:
        return special.gammaln(x), special.digamma(x)
    t = x + np.float32(1.0)  # x + 1
    lg = x * t  # will hold ln(x(x+1)(x+2))
    psi = np.reciprocal(x)  # will hold 1/x + 1/(x+1) + 1/(x+2)
    r = np.reciprocal(t)
    psi += r
    t += 1.0  # x + 2
    lg *= t
    np.reciprocal(t, out=r)
    psi += r
    np.log(lg, out=lg)
    t += 1.0  # y = x + 3
    np.reciprocal(t, out=r)  # 1/y
    r2 = r * r
    log_y = np.log(t)
    # ψ(y) = ln y − 1/(2y) − Σ c_k y^(−2k)
    c = _DIGAMMA_SERIES
    acc = r2 * np.float32(c[3])
    for ck in c[2::-1]:
        acc += ck
        acc *= r2
    acc += 0.5 * r
    acc += psi
    np.subtract(log_y, acc, out=psi)
    # lnΓ(y) = (y − ½)(ln y − 1) − ½ + ½ln(2π) + Σ c_k y^(1−2k): the first term written this way
    # cancels less than (y − ½) ln y − y in float32.
    c = _LGAMMA_SERIES
    acc = r2 * np.float32(c[3])
    for ck in c[2::-1]:
        acc += ck
        acc *= r2 if ck != c[0] else r
    acc -= lg
    acc += _HALF_LOG_2PI - 0.5
    t -= 0.5
    log_y -= 1.0
    t *= log_y
    np.add(t, acc, out=lg)
    return lg, psi


def beta_log_prob(action: Array, alpha: Array, beta: Array) -> Array:
    """log density of each action component [-], same shape as the inputs.

    log p = (α-1)·ln x + (β-1)·ln(1-x) − ln B(α, β), with ln B = lnΓ(α) + lnΓ(β) − lnΓ(α+β).
    """
    x = _clip_action(action)
    lg_a, lg_b, lg_ab = (lgamma_digamma(a)[0] for a in (alpha, beta, alpha + beta))
    log_b = lg_a + lg_b - lg_ab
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
    lg, psi = lgamma_digamma(np.stack([alpha, beta, alpha + beta]))
    log_b = lg[0] + lg[1] - lg[2]
    logp = (alpha - 1.0) * log_x + (beta - 1.0) * log_1mx - log_b
    dt = alpha.dtype
    return (
        logp.astype(dt, copy=False),
        (log_x - psi[0] + psi[2]).astype(dt, copy=False),
        (log_1mx - psi[1] + psi[2]).astype(dt, copy=False),
    )


def log_actions(action: Array) -> Array:
    """[ln x | ln(1 − x)] (n, 2·A) of the actions x (n, A), kept inside (0, 1) by ``ACTION_EPS``.

    The action-only part of the Beta log-density: the trainer computes it once per batch for
    :func:`head_log_prob` instead of once per gradient step. The result is the transpose of a
    C-ordered (2·A, n) array, the layout :func:`head_log_prob` works in.
    """
    n, a = action.shape
    x = _clip_action(action).T
    out = np.empty((2 * a, n), dtype=action.dtype)
    np.log(x, out=out[:a])
    np.negative(x, out=x)
    np.log1p(x, out=out[a:])
    return out.T


_SUM_WEIGHTS: dict[tuple[int, Any], tuple[Array, Array]] = {}


def _sum_weights(a: int, dtype: Any) -> tuple[Array, Array]:
    """(ones(2A), [+1]·2A ++ [−1]·A): the sums over pumps of :func:`head_log_prob` as products."""
    key = (a, np.dtype(dtype))
    if key not in _SUM_WEIGHTS:
        ones = np.ones(2 * a, dtype=dtype)
        _SUM_WEIGHTS[key] = (ones, np.concatenate([ones, -ones[:a]]))
    return _SUM_WEIGHTS[key]


def head_log_prob(z: Array, action: Array, log_x: Array | None = None) -> tuple[Array, Array, Array]:
    """Joint log-density of the actions under the Beta head ``z``, and its gradient wrt ``z``.

    ``z`` (n, 2·A) is the network head (:func:`beta_params`), ``action`` (n, A) in [0, 1];
    ``log_x`` is :func:`log_actions` of ``action`` when the caller has it (read only).
    Returns ``logp`` (n,) = Σ_pumps log p [nats], ``dlogp_dz`` (n, 2·A) and ``ab`` (n, 2·A) =
    [α | β]. The same maths as :func:`beta_params` + :func:`beta_log_prob_with_grad` with the
    chain rule dα/dz = sigmoid(z), fused so the training step makes one pass: one call of the
    special functions on [α | β | α+β], the sums over pumps as products with weight vectors,
    sigmoid(z) = exp(z − softplus(z)) from the softplus already computed.

    Internally every array is (components, n) — pumps down, rows across — so that each
    operation, slices included, runs along contiguous rows of n numbers (numpy's slow path is
    a short inner axis). Inputs that are transposes of C-ordered arrays (as
    :func:`~wetwell.control.ppo.network.forward` and :func:`log_actions` return them) are read
    without a copy; the returned (n, ·) arrays are such transposes.
    """
    n, two_a = z.shape
    a = two_a // 2
    dt = z.dtype
    zt = z.T
    e = np.abs(zt)
    np.negative(e, out=e)
    np.exp(e, out=e)
    np.log1p(e, out=e)
    sp = np.maximum(zt, 0.0)
    sp += e  # softplus(z) = [α − 1 | β − 1]
    args = np.empty((3 * a, n), dtype=dt)
    np.add(sp, 1.0, out=args[:two_a])
    np.add(args[:a], args[a:two_a], out=args[two_a:])
    lg, psi = lgamma_digamma(args)
    lxt = (log_actions(action) if log_x is None else log_x).T
    ones, signs = _sum_weights(a, dt)
    # logp = Σ (α−1) ln x + (β−1) ln(1−x) − lnΓ(α) − lnΓ(β) + lnΓ(α+β)
    logp = ones @ np.multiply(sp, lxt, out=e)
    logp -= signs @ lg
    # ∂logp/∂α = ln x − ψ(α) + ψ(α+β), ∂logp/∂β = ln(1−x) − ψ(β) + ψ(α+β)
    grad = np.subtract(lxt, psi[:two_a])
    grad[:a] += psi[two_a:]
    grad[a:] += psi[two_a:]
    sig = np.subtract(zt, sp, out=sp)
    np.exp(sig, out=sig)  # sigmoid(z)
    grad *= sig
    return logp, grad.T, args[:two_a].T


def beta_entropy(alpha: Array, beta: Array) -> Array:
    """Differential entropy of each component [nats].

    H = ln B(α,β) − (α−1)ψ(α) − (β−1)ψ(β) + (α+β−2)ψ(α+β).
    """
    ab = alpha + beta
    lg, psi = lgamma_digamma(np.stack([alpha, beta, ab]))  # one call of the special functions
    h = lg[0] + lg[1] - lg[2] - (alpha - 1.0) * psi[0] - (beta - 1.0) * psi[1] + (ab - 2.0) * psi[2]
    return h.astype(alpha.dtype, copy=False)


def beta_entropy_grad(alpha: Array, beta: Array) -> tuple[Array, Array]:
    """(∂H/∂α, ∂H/∂β) = (−(α−1)ψ₁(α) + (α+β−2)ψ₁(α+β), −(β−1)ψ₁(β) + (α+β−2)ψ₁(α+β)).

    ψ₁ is the trigamma function, ζ(2, ·) (Hurwitz zeta).
    """
    tri_ab = (alpha + beta - 2.0) * special.zeta(2.0, alpha + beta)
    d_alpha = -(alpha - 1.0) * special.zeta(2.0, alpha) + tri_ab
    d_beta = -(beta - 1.0) * special.zeta(2.0, beta) + tri_ab
    return d_alpha.astype(alpha.dtype, copy=False), d_beta.astype(alpha.dtype, copy=False)
