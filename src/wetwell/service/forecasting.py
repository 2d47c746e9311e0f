"""Live intake forecasts from a rolling window of readings (DIGEST §3, used as in §6).

:class:`RollingForecast` keeps the last ``history_steps`` intake readings [m³/h] and asks a
forecaster for the quantile forecasts at each step. The forecaster is pluggable: anything
with ``history_steps`` and ``predict_one(history_m3h, issue_time) -> (n_quantiles, H)``, such
as the model ``wetwell forecast fit`` saves (loaded by :func:`wetwell.service.policies.load_forecaster`).

The policy reads only some of the forecaster's rows (the contract of
:class:`~wetwell.control.ppo.policy.ForecastSpec`: e.g. q25/q50/q75 of the seven quantiles
``forecast fit`` issues, leads 1…20). :func:`forecast_selection` works out which rows and
leads those are, once, at start, and refuses a forecaster that cannot supply them;
:class:`RollingForecast` then returns just that block each step.

A forecast is *unavailable* (``None``) while the window is still filling, when the latest
intake reading is invalid or more than half the window is missing (older gaps are filled by
the forecaster from earlier values, as in the evaluation's episode forecasts), or when the model raises or returns non-finite values; the
service then tells the supervisor, which falls back to the rule control if the policy needs
forecasts.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.control.base import FloatArray
from wetwell.control.ppo.policy import ForecastSpec
from wetwell.errors import ConfigError

#: A window with more missing intake values than this share gives no forecast.
MAX_MISSING_SHARE = 0.5
#: Two quantile levels closer than this are the same level.
_Q_TOL = 1e-6


@runtime_checkable
class Forecaster(Protocol):
    """What the service needs of an intake forecaster."""

    history_steps: int

    def predict_one(self, history_m3h: FloatArray, issue_time: pd.Timestamp) -> FloatArray:
        """Quantile forecasts (n_quantiles, H) [m³/h] issued at ``issue_time`` from the history
        (oldest first, the last entry is the reading at ``issue_time``)."""
        ...


@dataclass(frozen=True)
class Selection:
    """Rows (quantiles) and columns (leads) of the forecaster's output the policy reads."""

    rows: tuple[int, ...]
    leads: tuple[int, ...]
    note: str

    def apply(self, out: FloatArray) -> FloatArray:
        return np.asarray(out, dtype=float)[np.ix_(self.rows, self.leads)]


def _describe_forecaster(quantiles: Sequence[float], leads: Sequence[int], step_s: float | None) -> str:
    qs = "/".join(f"q{q * 100:g}" for q in quantiles)
    step = "unknown step" if step_s is None else f"{step_s:g} s"
    return f"quantiles {qs}, leads {min(leads)}…{max(leads)} at {step}"


def forecast_selection(spec: ForecastSpec, forecaster: object, where: str = "--forecaster") -> Selection:
    """Which of ``forecaster``'s rows and leads give the policy's ``spec``; ConfigError if none do.

    The forecaster describes itself with ``quantiles`` (its output rows), ``leads`` (or
    ``horizon``: leads 1…H) and ``step_s``; a forecaster that does not is taken at its word
    when its output already has the policy's shape (checked every step). Bridged: extra
    quantiles (dropped), a longer horizon (cut). Refused: a missing quantile, a shorter
    horizon, another step, and perfect forecasts (no forecaster has them in operation).
    """
    policy_side = f"the policy reads {spec.describe()}"
    if spec.kind == "perfect":
        raise ConfigError(
            f"{policy_side}: only a simulation has the future intake; run a policy trained with "
            "forecasts = probabilistic or none in the service"
        )
    quantiles = getattr(forecaster, "quantiles", None)
    leads = getattr(forecaster, "leads", None)
    horizon_attr = getattr(forecaster, "horizon", None)
    if leads is None and horizon_attr is not None:
        leads = list(range(1, int(horizon_attr) + 1))
    step_s = getattr(forecaster, "step_s", None)
    if quantiles is None or leads is None:
        n_rows, horizon = spec.shape
        return Selection(tuple(range(n_rows)), tuple(range(horizon)), "forecaster output used as it is")
    quantiles = [float(q) for q in quantiles]
    leads = [int(k) for k in leads]
    side = f"{where} issues {_describe_forecaster(quantiles, leads, step_s)}"
    if step_s is not None and abs(float(step_s) - spec.step_s) > 1e-9:
        raise ConfigError(f"{side} but {policy_side}; fit the forecaster on this station's grid")
    rows = []
    for q in spec.quantiles:
        hit = [i for i, fq in enumerate(quantiles) if abs(fq - q) < _Q_TOL]
        if not hit:
            raise ConfigError(
                f"{side} but {policy_side}: q{q * 100:g} is missing; refit with "
                f"`wetwell forecast fit --quantiles …` including {q:g}"
            )
        rows.append(hit[0])
    missing = [k for k in range(1, spec.horizon + 1) if k not in leads]
    if missing:
        raise ConfigError(
            f"{side} but {policy_side}: leads {missing[0]}…{missing[-1]} are missing; refit the "
            f"forecaster with --horizon {spec.horizon} or more"
        )
    cols = tuple(leads.index(k) for k in range(1, spec.horizon + 1))
    note = f"{spec.describe()} selected from {_describe_forecaster(quantiles, leads, step_s)}"
    return Selection(tuple(rows), cols, note)


class RollingForecast:
    """The rolling window and the last forecast, with the reason when there is none.

    ``selection`` (from :func:`forecast_selection`) picks the policy's rows and leads out of
    the forecaster's output; without it the output is returned whole.
    """

    def __init__(self, forecaster: Forecaster, selection: Selection | None = None) -> None:
        self.forecaster = forecaster
        self.selection = selection
        self.history_steps = int(forecaster.history_steps)
        if self.history_steps < 1:
            raise ValueError(f"forecaster.history_steps must be ≥ 1, got {self.history_steps}")
        self._window: deque[float] = deque(maxlen=self.history_steps)
        self.reason = "no readings yet"

    @property
    def filled(self) -> int:
        """Values in the window (``history_steps`` when full)."""
        return len(self._window)

    def push(self, inflow_m3h: float) -> None:
        """Add this step's intake [m³/h]: the reading, or the held value when it was invalid."""
        self._window.append(float(inflow_m3h))

    def prefill(self, history_m3h: npt.ArrayLike) -> int:
        """Put older intake values [m³/h] (oldest first, on the control grid) in the window.

        Called once at start with the history a service found (an export, its own log);
        returns how many values the window holds afterwards.
        """
        values = np.asarray(history_m3h, dtype=float).ravel()[-self.history_steps :]
        self._window.clear()
        self._window.extend(float(v) for v in values)
        return len(self._window)

    def forecast(self, issue_time: pd.Timestamp) -> FloatArray | None:
        """Forecasts issued now, or None (see :attr:`reason`)."""
        if len(self._window) < self.history_steps:
            self.reason = f"warm-up {len(self._window)}/{self.history_steps} steps"
            return None
        history = np.fromiter(self._window, dtype=float, count=len(self._window))
        missing = int((~np.isfinite(history)).sum())
        if not np.isfinite(history[-1]) or missing > self.history_steps * MAX_MISSING_SHARE:
            where = (
                "the latest intake reading is"
                if not np.isfinite(history[-1])
                else f"{missing} intake readings are"
            )
            self.reason = f"{where} invalid in the window ({missing}/{self.history_steps} missing)"
            return None
        # Older gaps are left to the forecaster, which fills them from earlier values as the
        # evaluation's episode forecasts do (``predict_one`` / ``predict_array(impute=True)``).
        try:
            out = np.asarray(self.forecaster.predict_one(history, issue_time), dtype=float)
        except Exception as err:
            self.reason = f"forecaster raised {type(err).__name__}: {err}"
            return None
        if out.ndim != 2 or not np.isfinite(out).all():
            self.reason = f"forecaster returned shape {out.shape} or non-finite values"
            return None
        if self.selection is not None:
            try:
                out = self.selection.apply(out)
            except IndexError:
                self.reason = f"forecaster returned shape {out.shape}, too small for the policy's rows"
                return None
        self.reason = ""
        return out
