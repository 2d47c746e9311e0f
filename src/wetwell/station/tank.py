"""The wet well: level ↔ volume, mass balance, bypass above the alarm level, overflow.

The level→volume relation is either prismatic (``V = A h``) or a piecewise-linear table
(real wells and inflow tunnels are not prismatic). Above ``levels.alarm_m`` a share of the
intake is bypassed to the outfall (the SCADA still records the full intake, as in the
paper's data, DIGEST §1); water that would rise above ``levels.overflow_m`` spills.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.units import SECONDS_PER_HOUR

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TankGeometry:
    """Level [m] ↔ volume [m³] as a monotone piecewise-linear table (two rows if prismatic)."""

    level_m: FloatArray
    volume_m3: FloatArray

    @classmethod
    def from_station(cls, station: Station) -> TankGeometry:
        t = station.tank
        if t.plan_area_m2 is not None:
            top = station.levels.overflow_m
            return cls(np.array([0.0, top]), np.array([0.0, t.plan_area_m2 * top]))
        assert t.level_m is not None and t.volume_m3 is not None
        return cls(np.asarray(t.level_m, dtype=float), np.asarray(t.volume_m3, dtype=float))

    def volume(self, level_m: npt.ArrayLike) -> FloatArray:
        """Stored volume [m³] at ``level_m``; linear extrapolation beyond the table."""
        return _interp_extrap(np.asarray(level_m, dtype=float), self.level_m, self.volume_m3)

    def level(self, volume_m3: npt.ArrayLike) -> FloatArray:
        """Level [m] that holds ``volume_m3``; linear extrapolation beyond the table.

        A flat sump (equal volumes in the first rows) holds its volume at every level up to
        its top: the inverse starts there (the top of the sump)."""
        k = int(np.flatnonzero(self.volume_m3 == self.volume_m3[0])[-1])
        return _interp_extrap(np.asarray(volume_m3, dtype=float), self.volume_m3[k:], self.level_m[k:])

    def area_m2(self, level_m: npt.ArrayLike) -> FloatArray:
        """Plan area [m²] at ``level_m`` (slope of the table)."""
        slopes = np.diff(self.volume_m3) / np.diff(self.level_m)
        idx = np.clip(np.searchsorted(self.level_m, level_m, side="right") - 1, 0, slopes.size - 1)
        return slopes[idx]


def _interp_extrap(x: FloatArray, xp: FloatArray, fp: FloatArray) -> FloatArray:
    y = np.interp(x, xp, fp)
    if x.ndim == 0:
        if xp[0] <= x <= xp[-1]:
            return y  # the common case on the simulation's hot path
    elif x.size == 0 or (x.min() >= xp[0] and x.max() <= xp[-1]):
        return y
    lo_slope = (fp[1] - fp[0]) / (xp[1] - xp[0])
    hi_slope = (fp[-1] - fp[-2]) / (xp[-1] - xp[-2])
    y = np.where(x < xp[0], fp[0] + (x - xp[0]) * lo_slope, y)
    return np.where(x > xp[-1], fp[-1] + (x - xp[-1]) * hi_slope, y)


def bypass_m3h(inflow_m3h: npt.ArrayLike, level_m: npt.ArrayLike, alarm_m: float, share: float) -> FloatArray:
    """Intake diverted past treatment [m³/h]: ``share`` of the intake while above the alarm level."""
    return np.where(np.asarray(level_m) > alarm_m, share * np.asarray(inflow_m3h, dtype=float), 0.0)


def mass_balance(
    volume_m3: npt.ArrayLike,
    inflow_m3h: npt.ArrayLike,
    outflow_m3h: npt.ArrayLike,
    bypass_flow_m3h: npt.ArrayLike,
    dt_s: float,
    max_volume_m3: float,
) -> tuple[FloatArray, FloatArray]:
    """Volume after ``dt_s`` [m³] and the volume spilled over the top [m³].

    ``V' = V + (Q_in − Q_bypass − Q_out) dt``; anything above ``max_volume_m3`` (the volume
    at the overflow level) spills, and the volume never goes below 0.
    """
    dv = (
        (np.asarray(inflow_m3h) - np.asarray(bypass_flow_m3h) - np.asarray(outflow_m3h))
        * dt_s
        / SECONDS_PER_HOUR
    )
    v = np.asarray(volume_m3, dtype=float) + dv
    spill = np.maximum(v - max_volume_m3, 0.0)
    return np.clip(v, 0.0, max_volume_m3), spill
