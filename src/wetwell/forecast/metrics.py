"""Scores of probabilistic forecasts from quantiles (paper Appendix A; Pinson et al.).

All functions are pure and vectorised. ``y`` is ``(n,)`` observations [m³/h]; ``q`` is
``(n, n_quantiles)`` quantile forecasts [m³/h] in the order of ``taus`` (ascending).

CRPS from quantiles (the quantile-score approximation, as in Taieb et al. 2016 cited
by the paper): ``CRPS(F, y) = 2 ∫₀¹ ρ_τ(y − F⁻¹(τ)) dτ ≈ (2/|Q|) Σ_τ ρ_τ(y − q_τ)`` with
the pinball loss ``ρ_τ(u) = max(τ u, (τ − 1) u)``. For a symmetric quantile set that
contains 0.5, a point forecast (all quantiles equal) scores exactly its absolute error,
like the true CRPS of a point mass.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def rearrange(q: FloatArray) -> FloatArray:
    """Sort quantiles along the last axis so they never cross (Chernozhukov et al. 2010)."""
    return np.sort(q, axis=-1)


def pinball(y: FloatArray, q: FloatArray, taus: Sequence[float]) -> FloatArray:
    """Pinball loss per row and quantile, ``(n, n_quantiles)`` [m³/h]."""
    u = np.asarray(y, dtype=float)[:, None] - np.asarray(q, dtype=float)
    t = np.asarray(taus, dtype=float)[None, :]
    return np.maximum(t * u, (t - 1.0) * u)


def crps_quantiles(y: FloatArray, q: FloatArray, taus: Sequence[float]) -> float:
    """Mean CRPS [m³/h] by the quantile-score approximation ``(2/|Q|) Σ_τ ρ_τ``."""
    return float(2.0 * pinball(y, q, taus).mean())


def mae(y: FloatArray, point: FloatArray) -> float:
    """Mean absolute error [m³/h]."""
    return float(np.mean(np.abs(np.asarray(y, dtype=float) - np.asarray(point, dtype=float))))


def empirical_proportion(y: FloatArray, q: FloatArray) -> FloatArray:
    """Share of observations below each quantile forecast, ``(n_quantiles,)`` [-]."""
    return np.asarray((np.asarray(y, dtype=float)[:, None] < q).mean(axis=0), dtype=float)


def calibration_deviation(y: FloatArray, q: FloatArray, taus: Sequence[float]) -> FloatArray:
    """Empirical minus nominal proportion per quantile [-] (0.01 = one percentage point)."""
    return empirical_proportion(y, q) - np.asarray(taus, dtype=float)


def central_pairs(taus: Sequence[float]) -> list[tuple[int, int, float]]:
    """Index pairs ``(lo, hi)`` of symmetric quantiles and their nominal coverage ``1 − 2τ``."""
    t = np.round(np.asarray(taus, dtype=float), 6)
    pairs = []
    for i, tau in enumerate(t):
        if tau < 0.5:
            j = np.flatnonzero(np.isclose(t, 1.0 - tau))
            if j.size:
                pairs.append((i, int(j[0]), float(round(1.0 - 2.0 * tau, 6))))
    return sorted(pairs, key=lambda p: p[2])


def sharpness(q: FloatArray, taus: Sequence[float]) -> dict[float, float]:
    """Mean width [m³/h] of each central interval, keyed by nominal coverage."""
    return {cov: float(np.mean(q[:, hi] - q[:, lo])) for lo, hi, cov in central_pairs(taus)}


def crps_rows(y: FloatArray, q: FloatArray, taus: Sequence[float]) -> FloatArray:
    """CRPS of each row [m³/h], ``(n,)``: the quantile-score approximation before the mean."""
    return np.asarray(2.0 * pinball(y, q, taus).mean(axis=1), dtype=float)


def day_block_ratio(
    num: FloatArray,
    den: FloatArray,
    day: npt.NDArray[np.int64],
    n_boot: int,
    rng: np.random.Generator,
    level: float = 0.95,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Ratio of sums ``Σ num / Σ den`` per column and its day-block bootstrap interval.

    ``num``, ``den`` are ``(n, m)`` scores per scored row (an issue time) and column (a
    lead); ``day`` labels each row's day. Whole days are resampled with replacement, so
    the dependence between issue times of one day (storms) stays inside a block. Returns
    ``(ratio, low, high)``, each ``(m,)``.
    """
    num, den = np.atleast_2d(np.asarray(num, dtype=float)), np.atleast_2d(np.asarray(den, dtype=float))
    _, inv = np.unique(np.asarray(day), return_inverse=True)
    n_days = int(inv.max()) + 1
    sum_n = np.zeros((n_days, num.shape[1]))
    sum_d = np.zeros((n_days, num.shape[1]))
    np.add.at(sum_n, inv, num)
    np.add.at(sum_d, inv, den)
    counts = rng.multinomial(n_days, np.full(n_days, 1.0 / n_days), size=n_boot).astype(float)
    boot = (counts @ sum_n) / (counts @ sum_d)
    a = (1.0 - level) / 2.0
    ratio = sum_n.sum(axis=0) / sum_d.sum(axis=0)
    return ratio, np.quantile(boot, a, axis=0), np.quantile(boot, 1.0 - a, axis=0)
