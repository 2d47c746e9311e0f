"""The level model: a linear regression from this step to the next level (DIGEST §4).

    h[k+1] = b0 + b1·h[k] + b2·Q_in[k] + b3·Q_out[k] + b4·(Q_in[k] − Q_out[k])

with ``h`` the level [m] and ``Q`` the step-mean flows [m³/h] on the control grid. The
intake and outflow terms and their difference are collinear, as in the paper's input set;
the coefficients are the minimum-norm least-squares solution, which gives the same
predictions as any other solution.

Transitions where either level is above ``levels.alarm_m`` are left out of the fit: there a
share of the intake bypasses the tank, so the recorded intake no longer balances the level.
The emulator applies the station's bypass share (``bypass.share``, a structure given in the
station file, not learned) to the intake above the alarm level instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

LEVEL_TERMS: Final = ("1", "level_m", "inflow_m3h", "outflow_m3h", "net_inflow_m3h")
MIN_TRANSITIONS: Final = 50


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


def transitions(episodes: pd.DataFrame, station: Station) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Inputs (n, 5), next level (n,) and a below-alarm mask of every step followed by one in the same episode."""
    ep = episodes["episode_id"].to_numpy()
    h = episodes["level_m"].to_numpy(dtype=float)
    q_in = episodes["inflow_m3h"].to_numpy(dtype=float)
    q_out = episodes["outflow_m3h"].to_numpy(dtype=float)
    has_next = np.flatnonzero(ep[:-1] == ep[1:])
    x = level_design(h[has_next], q_in[has_next], q_out[has_next])
    y = h[has_next + 1]
    ok = np.isfinite(x).all(axis=1) & np.isfinite(y)
    below = ok & (x[:, 1] <= station.levels.alarm_m) & (y <= station.levels.alarm_m)
    return x, y, below


def fit_level(episodes: pd.DataFrame, station: Station, source: str = "episodes") -> LevelModel:
    """Least-squares fit on the below-alarm transitions of ``episodes``."""
    x, y, below = transitions(episodes, station)
    if below.sum() < MIN_TRANSITIONS:
        raise DataError(
            f"{source}: only {int(below.sum())} step-to-step transitions below the alarm level "
            f"({station.levels.alarm_m} m); the level model needs {MIN_TRANSITIONS} — use more history"
        )
    coef, *_ = np.linalg.lstsq(x[below], y[below], rcond=None)
    return LevelModel(coef=np.asarray(coef))
