"""Unit conversions used at the edges (ingest, station file, OPC UA).

Inside the package every quantity is in the unit its name carries:
``_m``, ``_m3h``, ``_m3s``, ``_kw``, ``_hz``, ``_s``, ``_frac``.
"""

from __future__ import annotations

import re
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


#: Volumes [to m³] that an export may give per interval instead of a flow.
VOLUME_TO_M3: Final[dict[str, float]] = {"m3": 1.0, "l": 0.001, "ml": 1000.0}
_PER_INTERVAL = re.compile(
    r"^(?P<vol>m3|l|ml)/(?:(?P<n>\d+(?:\.\d+)?)\s*(?P<u>s|sec|min|h)|record|interval|sample)$"
)
_INTERVAL_UNIT_S: Final[dict[str, float]] = {"s": 1.0, "sec": 1.0, "min": 60.0, "h": 3600.0}


def volume_per_interval(unit: str) -> tuple[float, float | None] | None:
    """``(factor to m³, interval [s] or None)`` for a volume-per-interval unit, else None.

    ``"m3/15 min"`` → ``(1.0, 900.0)``: each value is the volume of a fixed 15 min;
    ``"l per interval"``, ``"m3/record"`` → ``(0.001 or 1.0, None)``: the volume of the record's
    own interval. (``ml`` is the megalitre, 1000 m³, as water utilities write it.)
    """
    key = unit.strip().lower().replace("³", "3").replace(" ", "")
    m = _PER_INTERVAL.match(key.replace("per", "/", 1))
    if m is None:
        return None
    factor = VOLUME_TO_M3[m.group("vol")]
    if m.group("n") is None:
        return factor, None
    return factor, float(m.group("n")) * _INTERVAL_UNIT_S[m.group("u")]
