"""The plant interface: the virtual station and the learned emulator look the same.

A controller drives either through :func:`wetwell.station.simulate.run_closed_loop`, so a
result on the emulator and on the physics differ only in the plant passed in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.control.base import PumpCommand

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class PlantStep:
    """The state after one control step and what it cost.

    Flows are means over the step [m³/h]; ``power_kw`` and ``freq_hz`` are per pump at the
    end of the step; ``energy_kwh`` is the electrical energy of all pumps over the step.
    """

    level_m: float
    outflow_m3h: float
    power_kw: FloatArray
    freq_hz: FloatArray
    energy_kwh: float
    bypass_m3: float = 0.0
    overflow_m3: float = 0.0


@runtime_checkable
class Plant(Protocol):
    station: Station

    def reset(self, level_m: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        """Start from a level [m] with the given pumps available; all pumps stopped."""
        ...

    def step(self, command: PumpCommand, inflow_m3h: float, online: npt.NDArray[np.bool_]) -> PlantStep:
        """Advance one control step (``station.step_s``) under ``command`` with the mean intake."""
        ...
