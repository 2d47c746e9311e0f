"""The controller protocol: what every controller sees and what it sends.

Today's rules, PPO and the perfect-information optimum all implement
:class:`Controller`; the same safety supervisor wraps each of them, and the same call
runs them on the virtual station or on the learned emulator (``wetwell.plant``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class PumpCommand:
    """Set-points for one control step, one entry per pump (station order).

    Exactly one of the two is given:

    * ``power_frac`` [-]: power set-point as a fraction of rated power in [0, 1] — what the
      learned controllers send (DIGEST §6). 0 means stopped. For a fixed-speed pump any
      value ≥ 0.5 means "run".
    * ``freq_hz`` [Hz]: drive frequency — what today's rule control sends. 0 means stopped.
    """

    power_frac: FloatArray | None = None
    freq_hz: FloatArray | None = None

    def __post_init__(self) -> None:
        if (self.power_frac is None) == (self.freq_hz is None):
            raise ValueError("PumpCommand needs exactly one of power_frac or freq_hz")

    @property
    def values(self) -> FloatArray:
        v = self.power_frac if self.power_frac is not None else self.freq_hz
        assert v is not None
        return v

    @property
    def running(self) -> BoolArray:
        """(n_pumps,) True where the command asks the pump to run."""
        return np.asarray(self.values > 0.0)


@dataclass(frozen=True)
class Observation:
    """What a controller sees at the start of a control step.

    ``forecast_m3h`` is ``None`` for controllers without forecasts, else an array of shape
    (n_quantiles, H) of intake forecasts [m³/h] for the next H steps (rows q25, q50, q75; or
    a single row of the actual future intake for perfect information). ``time_utc`` is the
    start of the step (UTC) where the caller knows it (the clean-out window and the tariff
    read it); ``price_per_kwh`` (H + 1,) the energy prices of this step and the next H as
    known at this moment [currency/kWh] (``wetwell.tariff.prices_ahead``), ``None`` without a
    tariff.
    """

    step: int
    level_m: float
    inflow_m3h: float
    online: BoolArray
    power_kw: FloatArray
    freq_hz: FloatArray
    forecast_m3h: FloatArray | None = None
    time_utc: pd.Timestamp | None = None
    price_per_kwh: FloatArray | None = None


@runtime_checkable
class Controller(Protocol):
    """Anything that turns an observation into a pump command."""

    def reset(self, station: Station) -> None:
        """Forget all internal state; called at the start of every episode."""
        ...

    def act(self, obs: Observation) -> PumpCommand:
        """The command for the coming control step."""
        ...
