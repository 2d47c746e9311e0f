"""Live intake forecasts from a rolling window of readings (DIGEST §3, used as in §6).

:class:`RollingForecast` keeps the last ``history_steps`` intake readings [m³/h] and asks a
forecaster for the quantile forecasts at each step. The forecaster is pluggable: anything
with ``history_steps`` and ``predict_one(history_m3h, issue_time) -> (n_quantiles, H)``, such
as the model ``wetwell forecast fit`` saves (loaded by :func:`wetwell.service.policies.load_forecaster`).

A forecast is *unavailable* (``None``) while the window is still filling, when the window
holds an invalid reading, or when the model raises or returns non-finite values; the
service then tells the supervisor, which falls back to the rule control if the policy needs
forecasts.
"""

from __future__ import annotations

from collections import deque
from typing import Protocol, runtime_checkable

import numpy as np
import pandas as pd

from wetwell.control.base import FloatArray


@runtime_checkable
class Forecaster(Protocol):
    """What the service needs of an intake forecaster."""

    history_steps: int

    def predict_one(self, history_m3h: FloatArray, issue_time: pd.Timestamp) -> FloatArray:
        """Quantile forecasts (n_quantiles, H) [m³/h] issued at ``issue_time`` from the history
        (oldest first, the last entry is the reading at ``issue_time``)."""
        ...


class RollingForecast:
    """The rolling window and the last forecast, with the reason when there is none."""

    def __init__(self, forecaster: Forecaster) -> None:
        self.forecaster = forecaster
        self.history_steps = int(forecaster.history_steps)
        if self.history_steps < 1:
            raise ValueError(f"forecaster.history_steps must be ≥ 1, got {self.history_steps}")
        self._window: deque[float] = deque(maxlen=self.history_steps)
        self.reason = "no readings yet"

    def push(self, inflow_m3h: float) -> None:
        """Add this step's intake [m³/h]: the reading, or the held value when it was invalid."""
        self._window.append(float(inflow_m3h))

    def forecast(self, issue_time: pd.Timestamp) -> FloatArray | None:
        """Forecasts issued now, or None (see :attr:`reason`)."""
        if len(self._window) < self.history_steps:
            self.reason = f"warm-up {len(self._window)}/{self.history_steps} steps"
            return None
        history = np.fromiter(self._window, dtype=float, count=len(self._window))
        if not np.isfinite(history).all():
            self.reason = f"{int((~np.isfinite(history)).sum())} invalid intake readings in the window"
            return None
        try:
            out = np.asarray(self.forecaster.predict_one(history, issue_time), dtype=float)
        except Exception as err:
            self.reason = f"forecaster raised {type(err).__name__}: {err}"
            return None
        if out.ndim != 2 or not np.isfinite(out).all():
            self.reason = f"forecaster returned shape {out.shape} or non-finite values"
            return None
        self.reason = ""
        return out
