"""Unit conversions used at the edges (ingest, station file, OPC UA).

Inside the package every quantity is in the unit its name carries:
``_m``, ``_m3h``, ``_m3s``, ``_kw``, ``_hz``, ``_s``, ``_frac``.
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

SECONDS_PER_HOUR: Final = 3600.0
GRAVITY_M_S2: Final = 9.81
WATER_DENSITY_KG_M3: Final = 1000.0

#: Factors to the canonical unit of each quantity kind.
FLOW_TO_M3H: Final[dict[str, float]] = {"m3/h": 1.0, "l/s": 3.6, "m3/s": 3600.0, "m3/min": 60.0}
LEVEL_TO_M: Final[dict[str, float]] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
POWER_TO_KW: Final[dict[str, float]] = {"kw": 1.0, "w": 0.001, "mw": 1000.0}
FREQ_TO_HZ: Final[dict[str, float]] = {"hz": 1.0}

UNIT_FACTORS: Final[dict[str, dict[str, float]]] = {
    "flow": FLOW_TO_M3H,
    "level": LEVEL_TO_M,
    "power": POWER_TO_KW,
    "frequency": FREQ_TO_HZ,
}


def m3h_to_m3s(flow_m3h: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """[m³/h] → [m³/s]."""
    return np.asarray(flow_m3h, dtype=float) / SECONDS_PER_HOUR


def m3s_to_m3h(flow_m3s: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """[m³/s] → [m³/h]."""
    return np.asarray(flow_m3s, dtype=float) * SECONDS_PER_HOUR


def unit_factor(kind: str, unit: str) -> float:
    """Factor that converts ``unit`` to the canonical unit of ``kind``.

    Raises KeyError with the accepted units when the unit is unknown.
    """
    table = UNIT_FACTORS[kind]
    key = unit.strip().lower().replace("³", "3")
    if key not in table:
        raise KeyError(f"unknown {kind} unit {unit!r}; accepted: {', '.join(sorted(table))}")
    return table[key]
