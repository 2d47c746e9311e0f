"""Drives: how a set-point becomes a pump speed.

* A variable-frequency drive realises either a frequency set-point [Hz] (what today's rule
  control sends) or a power set-point as a fraction of rated power [-] (what the learned
  controllers send, DIGEST §6), always within its min/max frequency.
* A soft starter runs the pump at rated speed or not at all.

A power set-point below ``control.power_stop_frac`` of rated stops the pump; above it the
drive finds the speed whose electrical power at the current head meets the set-point
(inverting the monotone power-versus-speed curve), clipped to the speed range — so a small set-point runs
the pump at minimum speed, as a real drive with a minimum-frequency limit does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.station.hydraulics import PumpSet, speed_at_power_kw

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True)
class DriveSet:
    """Per-pump drive limits as arrays (shape ``(n_pumps,)``)."""

    rated_freq_hz: FloatArray
    min_speed_ratio: FloatArray
    max_speed_ratio: FloatArray
    is_vfd: BoolArray
    power_stop_frac: float

    @classmethod
    def from_station(cls, station: Station) -> DriveSet:
        rated = np.array([p.drive.rated_freq_hz for p in station.pumps])
        return cls(
            rated_freq_hz=rated,
            min_speed_ratio=np.array([p.drive.min_freq_hz for p in station.pumps]) / rated,
            max_speed_ratio=np.array([p.drive.max_freq_hz for p in station.pumps]) / rated,
            is_vfd=station.is_vfd,
            power_stop_frac=station.control.power_stop_frac,
        )


def speed_from_frequency(freq_hz: npt.ArrayLike, online: npt.ArrayLike, drives: DriveSet) -> FloatArray:
    """Speed ratio [-] realised for a frequency set-point; 0 where stopped or offline.

    A VFD clips to its min/max frequency; a fixed-speed pump runs at rated speed whenever its
    set-point is positive.
    """
    f = np.asarray(freq_hz, dtype=float)
    run = (f > 0.0) & np.asarray(online, dtype=bool)
    s_vfd = np.clip(f / drives.rated_freq_hz, drives.min_speed_ratio, drives.max_speed_ratio)
    return np.where(run, np.where(drives.is_vfd, s_vfd, 1.0), 0.0)


def speed_from_power(
    power_frac: npt.ArrayLike,
    online: npt.ArrayLike,
    head_m: npt.ArrayLike,
    drives: DriveSet,
    pumps: PumpSet,
) -> FloatArray:
    """Speed ratio [-] whose electrical power at ``head_m`` meets ``power_frac`` of rated.

    ``power_frac`` has shape ``(..., n_pumps)``, ``head_m`` shape ``(...)`` (the common head
    of the rising main). Below ``power_stop_frac`` the pump stops; a fixed-speed pump runs
    at rated speed for any set-point ≥ 0.5. A VFD's speed is the exact inverse of the power
    curve at that head (:func:`wetwell.station.hydraulics.speed_at_power_kw`), clipped to the
    drive's range.
    """
    p = np.clip(np.asarray(power_frac, dtype=float), 0.0, 1.0)
    on = np.asarray(online, dtype=bool)
    h = np.asarray(head_m, dtype=float)[..., None]
    s_vfd = np.clip(
        speed_at_power_kw(p * pumps.rated_power_kw, h, pumps), drives.min_speed_ratio, drives.max_speed_ratio
    )
    run_vfd = on & drives.is_vfd & (p >= drives.power_stop_frac)
    run_fixed = on & ~drives.is_vfd & (p >= 0.5)
    return np.where(run_vfd, s_vfd, np.where(run_fixed, 1.0, 0.0))


def frequency_hz(speed_ratio: npt.ArrayLike, drives: DriveSet) -> FloatArray:
    """Drive frequency [Hz] of a speed ratio."""
    return np.asarray(speed_ratio, dtype=float) * drives.rated_freq_hz
