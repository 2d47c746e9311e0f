"""Other forms of the forecast inputs, for sweeps that test them (issue 23).

A sweep job's ``env_options.forecast_inputs`` (``forecasts: probabilistic`` only) replaces the
standard forecast block of :meth:`wetwell.observation.ObsLayout.standard` — the 3·H values
q25/q50/q75 [m³/h] — by:

=============  ======  ==============================================================
value          width   columns
=============  ======  ==============================================================
``quantiles``  3·H     the standard block (the default; the same as leaving it out)
``q50``        H       the median row only, ``fc_q50_kK`` [m³/h]
``delta``      3·H     every quantile less the current intake, ``fcd_qQ_kK`` = q − W [m³/h]
=============  ======  ==============================================================

Why: the 60 standard columns and the intake are one signal to 99 % of their variance (the
normaliser scales each column to unit variance, so the network reads the intake ~61 times
and the level once); ``delta`` leaves the intake in its own column and gives the forecast
only what it adds, the expected change. The layouts are built from the standard one, so the
other features, their bounds and :meth:`~wetwell.observation.ObsLayout.encode` are unchanged.

A policy trained on one of them names its columns in ``obs_names`` as any policy does, but
:meth:`~wetwell.observation.ObsLayout.for_names` (``wetwell evaluate``, the service) knows
only the standard layout and refuses it: these are experiments, evaluated by the sweep's own
final pass or by ``experiments/repro23/evaluate_runs.py``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Final

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.errors import ConfigError
from wetwell.observation import FLOW_BOUND_M3H, QUANTILES, Feature, ObsLayout, ObsSource

INPUTS: Final = ("quantiles", "q50", "delta")


def forecast_input_layout(
    station: Station, horizon: int, inputs: str, *, clock: bool = False, price_steps: int | None = None
) -> ObsLayout:
    """The probabilistic layout of ``station`` with its forecast block in the form ``inputs``
    (``clock``, ``price_steps``: as :meth:`~wetwell.observation.ObsLayout.standard`)."""
    if inputs not in INPUTS:
        raise ConfigError(f"env_options.forecast_inputs={inputs!r}: expected one of {', '.join(INPUTS)}")
    base = ObsLayout.standard(station, "probabilistic", horizon, clock=clock, price_steps=price_steps)
    if inputs == "quantiles":
        return base
    h = horizon
    if inputs == "q50":
        mid = QUANTILES.index(50)
        names = tuple(f"fc_q50_k{k}" for k in range(1, h + 1))

        def take(s: ObsSource) -> npt.NDArray[np.generic]:
            return s.forecast_m3h[:, mid * h : (mid + 1) * h]

        block = Feature("forecast", names, 0.0, FLOW_BOUND_M3H, take)
    else:
        names = tuple(f"fcd_q{q}_k{k}" for q in QUANTILES for k in range(1, h + 1))

        def take(s: ObsSource) -> npt.NDArray[np.generic]:
            return np.asarray(s.forecast_m3h) - np.asarray(s.inflow_m3h)[:, None]

        block = Feature("forecast", names, -FLOW_BOUND_M3H, FLOW_BOUND_M3H, take)
    features = tuple(block if f.key == "forecast" else f for f in base.features)
    return replace(base, features=features)
