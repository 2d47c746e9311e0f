"""Calibration that follows the intake: conformal shifts and their online tracking.

Two pieces, pure functions of residuals and hit indicators:

* :func:`conformal_shifts` — split-conformal quantile regression: per quantile, the
  ``τ``-quantile of the residuals ``y − q̂_τ`` of a calibration window [m³/h], so that on
  that window a share ``τ`` of the observations falls below each shifted quantile.
* :func:`track_offsets` — the shifts kept calibrated as observations arrive (online
  quantile tracking, the "P" part of conformal PID control, Angelopoulos, Candès and
  Tibshirani, NeurIPS 2023): after each observation ``y`` of a forecast ``q_τ`` issued
  with shift ``θ``, ``θ ← θ + η (τ − 1{y < q_τ})``. Each miss below moves the quantile
  down by ``η (1 − τ)``, each hit up by ``η τ``; the share below therefore tends to ``τ``
  on any sequence (the long-run error is at most ``(θ_max − θ_min + η) / (η T)`` after
  ``T`` observations, whatever the distribution does), which a shift drawn once on a past
  window cannot promise when the season or the catchment changes.

A forecast of lead ``k`` issued at grid row ``i`` is observed at row ``i + k``; a shift
used at row ``i`` has seen exactly the observations of rows ``≤ i``. Each shift ``θ_τ`` is
updated against its own quantile ``q̂_τ + θ_τ``, never against the slot ``τ`` of the sorted
forecast that is served: once two tracked quantiles cross, the sorted slot of ``τ`` holds the
other one, whose hits do not respond to ``θ_τ``, and the two shifts run apart without bound
(a step of one unit on N(0, 1) quantiles drove them to ±1,200 in 5,000 updates). The batch path
(:func:`track_offsets`) and the one-issue-time path (:class:`OnlineTracker`, which the
service's ``predict_one`` drives) apply the same rule in the same order, so they give the
same quantiles (tested).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from wetwell.forecast.metrics import rearrange

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

# Tracking step as a share of the median's MAE (`wetwell forecast fit --adapt-rate`), from the
# issue-21 study (docs/forecast.md): on 2-min data (60 days, a year) and 3 years of hourly data,
# 0.02 held every lead within 0.6 points at the lowest CRPS of the three rates tried; 0.05
# calibrates as well at 0.6-2.2 % more CRPS at the worst lead, 0.1 at 3-7 % (a lead-k forecast
# is scored k steps late).
DEFAULT_ADAPT_RATE = 0.02


def conformal_shifts(y: FloatArray, q: FloatArray, taus: npt.ArrayLike) -> FloatArray:
    """Split-conformal shift per quantile [m³/h], ``(n_quantiles,)``.

    ``y`` ``(n,)`` observations, ``q`` ``(n, n_quantiles)`` forecasts [m³/h]; the shift of
    quantile ``τ`` is the ``τ``-quantile (inverted CDF) of ``y − q_τ``.
    """
    r = np.asarray(y, dtype=float)[:, None] - np.asarray(q, dtype=float)
    t = np.asarray(taus, dtype=float)
    return np.array([np.quantile(r[:, j], tj, method="inverted_cdf") for j, tj in enumerate(t)])


def step_sizes(y: FloatArray, median: FloatArray, rate: float) -> float:
    """Tracking step ``η`` [m³/h] of one lead: ``rate`` × mean absolute error of the median.

    Scale-free: the same ``rate`` serves a 500 m³/h and a 10,000 m³/h station.
    """
    err = np.abs(np.asarray(y, dtype=float) - np.asarray(median, dtype=float))
    err = err[np.isfinite(err)]
    return float(rate * err.mean()) if err.size else 0.0


def _update(theta: FloatArray, issued: FloatArray, y: float, taus: FloatArray, eta: float) -> None:
    """One observation ``y`` of quantiles ``issued`` ``(n_quantiles,)``: ``θ += η (τ − 1{y < q})``."""
    theta += eta * (taus - (y < issued))


def track_offsets(
    q_raw: FloatArray,
    y: FloatArray,
    issue_idx: IntArray,
    leads: npt.ArrayLike,
    taus: npt.ArrayLike,
    theta0: FloatArray,
    eta_m3h: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Quantiles issued with tracked shifts, in time order.

    Parameters
    ----------
    q_raw : ``(n_issue, n_leads, n_quantiles)`` uncalibrated quantiles [m³/h] at the grid
        rows ``issue_idx`` (ascending); NaN where no forecast was issued.
    y : ``(n_issue, n_leads)`` the observed targets [m³/h] (NaN: never observed, no update).
    leads : lead of each column [steps]; a forecast of lead ``k`` at row ``i`` is
        observed at row ``i + k`` and updates every forecast issued at rows ``≥ i + k``.
    theta0 : ``(n_leads, n_quantiles)`` starting shifts (the split-conformal ones) [m³/h].
    eta_m3h : ``(n_leads,)`` tracking steps [m³/h] (0: a fixed shift).

    Returns
    -------
    ``(issued, theta)``: the issued quantiles ``(n_issue, n_leads, n_quantiles)``, sorted,
    and the shifts after the last observation that arrived before the last issue.
    """
    q_raw = np.asarray(q_raw, dtype=float)
    n, n_leads, _ = q_raw.shape
    t = np.asarray(taus, dtype=float)
    k = np.asarray(leads, dtype=np.int64)
    idx = np.asarray(issue_idx, dtype=np.int64)
    theta = np.array(theta0, dtype=float, copy=True)
    out = np.full_like(q_raw, np.nan)
    own = np.full_like(q_raw, np.nan)  # each quantile with its own shift, unsorted: what θ_τ is scored on
    for a in range(n_leads):
        eta = float(eta_m3h[a])
        th = theta[a]
        # Observed row of each issue; the shift at issue j has seen issues whose observed row <= idx[j].
        seen_by = np.searchsorted(idx + k[a], idx, side="right")
        ptr = 0
        for j in range(n):
            while ptr < seen_by[j]:
                if eta > 0 and np.isfinite(y[ptr, a]) and np.isfinite(own[ptr, a, 0]):
                    _update(th, own[ptr, a], float(y[ptr, a]), t, eta)
                ptr += 1
            if np.isfinite(q_raw[j, a, 0]):
                own[j, a] = q_raw[j, a] + th
                out[j, a] = np.sort(own[j, a])
        theta[a] = th
    return out, theta


@dataclass
class OnlineTracker:
    """The tracked shifts of one forecaster fed one issue time at a time (``predict_one``).

    Keeps the forecasts issued within the last ``horizon`` steps; each call first
    scores those whose target time has come (reading the observed value from the
    history passed in), then shifts the new forecast. The updates of one call add up
    independently of their order (each reads its own issued quantiles), so they are
    applied at once. An issue time not after the previous one (a replay, a clock step
    back) drops the pending forecasts and keeps the shifts.
    """

    taus: FloatArray
    leads: IntArray
    theta: FloatArray  # (n_leads, n_quantiles) [m³/h]
    eta_m3h: FloatArray  # (n_leads,) [m³/h]
    step_ns: int
    # pending forecasts: issue times (P,), each quantile with its own shift when issued (unsorted:
    # what its shift is scored on) (P, n_leads, n_quantiles), scored (P, n_leads)
    issue_ns: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    issued: FloatArray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    done: npt.NDArray[np.bool_] = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    last_ns: int | None = None

    def issue(self, q_raw: FloatArray, history_m3h: FloatArray, issue_ns: int) -> FloatArray:
        """Shifted, sorted quantiles ``(n_leads, n_quantiles)`` for one issue time [m³/h].

        ``q_raw`` ``(n_leads, n_quantiles)`` uncalibrated; ``history_m3h`` the raw grid
        values up to ``issue_ns`` (the last at the issue time; NaN where missing). A
        forecast issued while the issue-time value is missing is served but not scored:
        the batch path issues none there.
        """
        n_leads = len(self.leads)
        if self.issued.shape[1:] != (n_leads, self.taus.size) or (
            self.last_ns is not None and issue_ns <= self.last_ns
        ):
            self.issue_ns = np.zeros(0, dtype=np.int64)
            self.issued = np.zeros((0, n_leads, self.taus.size))
            self.done = np.zeros((0, n_leads), dtype=bool)
        self.last_ns = issue_ns
        h = np.asarray(history_m3h, dtype=float)
        if self.issue_ns.size:
            target = self.issue_ns[:, None] + self.leads[None, :] * self.step_ns  # (P, n_leads)
            due = ~self.done & (target <= issue_ns)
            back = (issue_ns - target) // self.step_ns
            inside = due & (back < h.size)
            y = np.full(target.shape, np.nan)
            y[inside] = h[h.size - 1 - back[inside]]
            use = inside & np.isfinite(y)
            below = y[:, :, None] < self.issued  # (P, n_leads, n_quantiles)
            step = np.where(use[:, :, None], self.taus[None, None, :] - below, 0.0).sum(axis=0)
            self.theta += self.eta_m3h[:, None] * step
            self.done |= due
            keep = ~self.done.all(axis=1)
            self.issue_ns, self.issued, self.done = self.issue_ns[keep], self.issued[keep], self.done[keep]
        own = np.asarray(q_raw, dtype=float) + self.theta
        out = rearrange(own)
        if np.isfinite(h[-1]):  # a forecast from a filled issue-time value is not scored (as in the batch)
            self.issue_ns = np.append(self.issue_ns, np.int64(issue_ns))
            self.issued = np.concatenate([self.issued, own[None]], axis=0)
            self.done = np.concatenate([self.done, np.zeros((1, n_leads), dtype=bool)], axis=0)
        return out

    @property
    def pending(self) -> int:
        """Forecasts issued and not yet fully observed."""
        return int(self.issue_ns.size)
