"""The level model: a linear regression from this step to the next level (DIGEST §4).

    h[k+1] = b0 + b1·h[k] + b2·Q_in[k] + b3·Q_out[k] + b4·(Q_in[k] − Q_out[k])

with ``h`` the level [m] and ``Q`` the step-mean flows [m³/h] on the control grid; the
coefficients are ``LevelModel.coef`` over :data:`LEVEL_TERMS`. Two ways to fit it
(:func:`fit_level`, ``method``):

``"windows"`` (default) — mass balance over k-step windows. With b1 = 1 (a tank does not
revert to a mean level) the balance summed over ``k`` steps is

    h[t+k] − h[t] = k·b0 + b4·Σ_{i<k} (Q_in − Q_out)[t+i]

The recorded flows carry sensor noise (errors in variables): an ordinary least-squares fit
of this line is attenuated — on the virtual station to ≈ 0.5 of the true slope at k = 1
and still ≈ 0.8 at k = 20, because under closed-loop control the level, and so the summed
net inflow, stays bounded while the noise grows ∝ √k. The slope is therefore fitted by
instrumental variables: the instrument is the level change over the window widened by
:data:`INSTRUMENT_PAD_STEPS` on each side, h[t+k+p] − h[t−p]. It follows the true net inflow
of the window, is independent of the flow noise, and its level-sensor noise is independent
of that of h[t] and h[t+k] (grid steps p apart hold different samples). Fitted slope on 40
simulated days (docs/emulator.md): 1.00 × step_s/3600/area (OLS on the same windows 0.81,
one-step OLS 0.54). Only the net inflow enters: under closed loop the intake and outflow
sums move together, so separate slopes are ill-determined, and the mass balance weighs
them equally. b2 = b3 = 0, b4 holds the net-inflow slope, b0 the mean drift per step.

``"one_step"`` — the paper's fit: minimum-norm least squares of h[k+1] on all five terms
(the last three are collinear; any least-squares solution gives the same predictions). It
inherits the attenuation above (b4 ≈ half the true slope, b1 ≈ 0.99 with b0 pulling the
level to the rule control's set-point); kept to reproduce the paper.

Steps where a level is above ``levels.alarm_m`` are left out of both fits: there a share of
the intake bypasses the tank, so the recorded intake no longer balances the level. The
emulator applies the station's bypass share (``bypass.share``, a structure given in the
station file, not learned) to the intake above the alarm level instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]
LevelMethod = Literal["windows", "one_step"]

LEVEL_TERMS: Final = ("1", "level_m", "inflow_m3h", "outflow_m3h", "net_inflow_m3h")
MIN_TRANSITIONS: Final = 50
DEFAULT_LEVEL_METHOD: Final[LevelMethod] = "windows"
#: Window length of the default fit [steps]. Measured on the virtual station (40 and 120
#: days): the fitted slope / true slope is 1.06–1.10 at k = 10 with no padding, 1.00–1.01 at
#: 20 with 2-step padding, flat from 20 to 30; longer windows leave fewer of them below the alarm.
WINDOW_STEPS: Final = 20
#: Steps between the window's ends and the instrument's ends. Two steps keep one historian
#: sample of the level from falling into both (most samples are 2–3 min apart, a grid step 2).
INSTRUMENT_PAD_STEPS: Final = 2
#: Horizon of the open-loop score in ``emulator.json`` (``level_mae_cm_20_steps``) [steps].
SCORE_STEPS: Final = 20


def level_design(level_m: npt.ArrayLike, inflow_m3h: npt.ArrayLike, outflow_m3h: npt.ArrayLike) -> FloatArray:
    """Regression terms (n, 5) in the order of :data:`LEVEL_TERMS`."""
    h, q_in, q_out = (np.asarray(a, dtype=float) for a in (level_m, inflow_m3h, outflow_m3h))
    return np.stack([np.ones_like(h), h, q_in, q_out, q_in - q_out], axis=-1)


@dataclass(frozen=True)
class LevelModel:
    """``coef`` (5,) of :data:`LEVEL_TERMS`."""

    coef: FloatArray

    def next_level_m(
        self, level_m: npt.ArrayLike, inflow_m3h: npt.ArrayLike, outflow_m3h: npt.ArrayLike
    ) -> FloatArray:
        """Next level [m]; inputs broadcast. Written out (not a matmul) — it is on the hot path."""
        c = self.coef
        q_in, q_out = np.asarray(inflow_m3h), np.asarray(outflow_m3h)
        return np.asarray(c[0] + c[1] * np.asarray(level_m) + (c[2] + c[4]) * q_in + (c[3] - c[4]) * q_out)

    @property
    def net_inflow_slope_m_per_m3h(self) -> float:
        """Level rise in one step per m³/h of intake above outflow [m/(m³/h)] (true: step_s/3600/area)."""
        return float(self.coef[2] + self.coef[4])


def _arrays(episodes: pd.DataFrame) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
    """Episode id, level [m], intake and outflow [m³/h] of ``episodes`` (sorted by episode, step)."""
    return (
        episodes["episode_id"].to_numpy(dtype=np.int64),
        episodes["level_m"].to_numpy(dtype=float),
        episodes["inflow_m3h"].to_numpy(dtype=float),
        episodes["outflow_m3h"].to_numpy(dtype=float),
    )


def transitions(episodes: pd.DataFrame, station: Station) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Inputs (n, 5), next level (n,) and a below-alarm mask of every step followed by one in the same episode."""
    ep, h, q_in, q_out = _arrays(episodes)
    has_next = np.flatnonzero(ep[:-1] == ep[1:])
    x = level_design(h[has_next], q_in[has_next], q_out[has_next])
    y = h[has_next + 1]
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y)
    below = ok & (x[:, 1] <= station.levels.alarm_m) & (y <= station.levels.alarm_m)
    return x, y, below


def window_starts(episodes: pd.DataFrame, station: Station, k: int, pad: int = 0) -> IntArray:
    """Rows t whose span t−pad … t+k+pad lies in one episode, finite and at or below the alarm level.

    ``episodes`` sorted by episode and step; windows overlap (every start).
    """
    ep, h, q_in, q_out = _arrays(episodes)
    n = len(ep)
    if n < k + 2 * pad + 1:
        return np.zeros(0, dtype=np.int64)
    bad = ~(np.isfinite(h) & np.isfinite(q_in) & np.isfinite(q_out)) | (h > station.levels.alarm_m)
    bad_before = np.concatenate([[0], np.cumsum(bad)])
    t = np.arange(pad, n - k - pad, dtype=np.int64)
    lo, hi = t - pad, t + k + pad
    ok = (ep[lo] == ep[hi]) & (bad_before[hi + 1] == bad_before[lo])
    return t[ok]


def _fit_windows(episodes: pd.DataFrame, station: Station, k: int, pad: int, source: str) -> FloatArray:
    ep, h, q_in, q_out = _arrays(episodes)
    t = window_starts(episodes, station, k, pad)
    if t.size < MIN_TRANSITIONS:
        raise DataError(
            f"{source}: only {t.size} windows of {k + 2 * pad} steps below the alarm level "
            f"({station.levels.alarm_m} m) inside one episode; the level model needs {MIN_TRANSITIONS} — "
            f"use more history or method='one_step'"
        )
    net_sum = np.concatenate([[0.0], np.cumsum(q_in - q_out)])
    dh = h[t + k] - h[t]
    x = np.stack([np.full(t.size, float(k)), net_sum[t + k] - net_sum[t]], axis=1)
    z = np.stack([np.ones(t.size), h[t + k + pad] - h[t - pad]], axis=1)
    # Just-identified IV: b = (Zᵀ X)⁻¹ Zᵀ y.
    b0, b4 = np.linalg.solve(z.T @ x, z.T @ dh)
    return np.array([b0, 1.0, 0.0, 0.0, b4])


def fit_level(
    episodes: pd.DataFrame,
    station: Station,
    source: str = "episodes",
    *,
    method: LevelMethod = DEFAULT_LEVEL_METHOD,
    window_steps: int = WINDOW_STEPS,
    pad_steps: int = INSTRUMENT_PAD_STEPS,
) -> LevelModel:
    """Fit the level model on the below-alarm steps of ``episodes`` (sorted by episode and step).

    ``method``: ``"windows"`` (mass balance over ``window_steps``-step windows, level
    coefficient 1, instrumental variables; the default) or ``"one_step"`` (the paper's least
    squares on step-to-step transitions). See the module docstring.
    """
    if method == "windows":
        if window_steps < 1 or pad_steps < 1:
            raise ValueError(
                f"window_steps and pad_steps must be at least 1, got {window_steps}, {pad_steps}"
            )
        return LevelModel(coef=_fit_windows(episodes, station, window_steps, pad_steps, source))
    if method != "one_step":
        raise ValueError(f"level method must be 'windows' or 'one_step', got {method!r}")
    x, y, below = transitions(episodes, station)
    if below.sum() < MIN_TRANSITIONS:
        raise DataError(
            f"{source}: only {int(below.sum())} step-to-step transitions below the alarm level "
            f"({station.levels.alarm_m} m); the level model needs {MIN_TRANSITIONS} — use more history"
        )
    coef, *_ = np.linalg.lstsq(x[below], y[below], rcond=None)
    return LevelModel(coef=np.asarray(coef))


def open_loop_level_errors_m(
    model: LevelModel, episodes: pd.DataFrame, station: Station, k: int = SCORE_STEPS
) -> FloatArray:
    """Level error [m] after ``k`` steps of the model alone, driven by the recorded flows.

    From every window start of :func:`window_starts` (below the alarm level, overlapping) the
    model runs from the recorded level with the recorded intake and outflow; the error is the
    model's level after ``k`` steps minus the recorded one. Shape (n_windows,).
    """
    _, h, q_in, q_out = _arrays(episodes)
    t = window_starts(episodes, station, k)
    pred = h[t]
    for i in range(k):
        pred = model.next_level_m(pred, q_in[t + i], q_out[t + i])
    return np.asarray(pred - h[t + k])
