"""The reward of DIGEST §6: r = c1·r_level + c2·r_power.

``r_level`` = R+ when ``levels.band_low_m ≤ h ≤ levels.band_high_m`` (h the level reached by
the step), else R−; ``r_power`` = −Σ P_i / P_installed with P_i the power each pump draws
[kW] and P_installed = ``station.installed_power_kw``. Paper values: R+ = 3, R− = −600,
c1 = 1, c2 = 0.4 (Appendix B).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from wetwell.config import Station

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


def in_band(level_m: npt.ArrayLike, station: Station) -> BoolArray:
    """True where the level [m] lies within the band [band_low_m, band_high_m]."""
    h = np.asarray(level_m)
    lv = station.levels
    return np.asarray((h >= lv.band_low_m) & (h <= lv.band_high_m))


def reward(
    level_m: npt.ArrayLike,
    total_power_kw: npt.ArrayLike,
    station: Station,
    r_plus: float = 3.0,
    r_minus: float = -600.0,
    c1: float = 1.0,
    c2: float = 0.4,
) -> FloatArray:
    """Reward [paper units] of reaching ``level_m`` [m] while drawing ``total_power_kw`` [kW]."""
    r_level = np.where(in_band(level_m, station), r_plus, r_minus)
    r_power = -np.asarray(total_power_kw, dtype=float) / station.installed_power_kw
    return np.asarray(c1 * r_level + c2 * r_power, dtype=np.float64)
