"""What counts as an alarm, defined once for training, evaluation, the KPIs and the optimum.

Three level conditions of the station file's ``levels:`` (DIGEST §1, §6), as pure
vectorised functions of the level [m]:

| function | condition | used by |
|---|---|---|
| :func:`in_band` | ``band_low_m ≤ h ≤ band_high_m`` | the reward's level term; training ends an episode outside it |
| :func:`above_alarm` | ``h > alarm_m − margin_m`` | alarm records of the evaluation env and the KPIs (margin 0); the optimum plans with its discretisation margin |
| :func:`dry_running` | ``h < band_low_m`` | dry-running records of the KPIs; the optimum counts them as alarms |
| :func:`cleaned` | ``h ≤ cleanout.level_m + cleanout.tolerance_m`` | a clean-out reached (the rules end their pump-down, the KPIs count it) |

:func:`events` counts entries into a condition (rising edges, plus one when a record starts
inside it), for alarm and dry-running events alike.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import numpy.typing as npt

from wetwell.config import Cleanout, Levels

BoolArray = npt.NDArray[np.bool_]


class Band(Protocol):
    """Anything with a band: the station's :class:`~wetwell.config.Levels`, a :class:`~wetwell.reward.Reward`."""

    @property
    def band_low_m(self) -> float: ...

    @property
    def band_high_m(self) -> float: ...


def in_band(level_m: npt.ArrayLike, levels: Band) -> BoolArray:
    """True where the level [m] lies within the band [``band_low_m``, ``band_high_m``]."""
    h = np.asarray(level_m)
    return np.asarray((h >= levels.band_low_m) & (h <= levels.band_high_m))


def above_alarm(level_m: npt.ArrayLike, levels: Levels, margin_m: float = 0.0) -> BoolArray:
    """True where the level [m] is above ``alarm_m − margin_m`` (an alarm record at margin 0)."""
    return np.asarray(np.asarray(level_m) > levels.alarm_m - margin_m)


def dry_running(level_m: npt.ArrayLike, levels: Levels) -> BoolArray:
    """True where the level [m] is below the band's low edge ``band_low_m`` (pumps near dry running)."""
    return np.asarray(np.asarray(level_m) < levels.band_low_m)


def cleaned(level_m: npt.ArrayLike, cleanout: Cleanout) -> BoolArray:
    """True where the level [m] has reached the clean-out level (within its tolerance)."""
    return np.asarray(np.asarray(level_m) <= cleanout.level_m + cleanout.tolerance_m)


def events(flags: npt.ArrayLike) -> int:
    """Entries into a condition along one record: rising edges, plus one if it starts inside."""
    f = np.asarray(flags, dtype=bool)
    if f.size == 0:
        return 0
    return int(f[0]) + int(np.count_nonzero(f[1:] & ~f[:-1]))
