"""The paper's reward of one level and power, as a function: a thin face of :class:`wetwell.reward.Reward`.

Kept for callers that score a (level, power) pair with the paper's weights (the service's
transition log, the PPO benchmark); the reward itself is defined in :mod:`wetwell.reward`.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from wetwell.config import Station
from wetwell.reward import Reward, RewardWeights, StepOutcome

FloatArray = npt.NDArray[np.float64]


def reward(
    level_m: npt.ArrayLike,
    total_power_kw: npt.ArrayLike,
    station: Station,
    r_plus: float = 3.0,
    r_minus: float = -600.0,
    c1: float = 1.0,
    c2: float = 0.4,
) -> FloatArray:
    """Reward [paper units] of reaching ``level_m`` [m] while drawing ``total_power_kw`` [kW] in total."""
    weights = RewardWeights(r_plus=r_plus, r_minus=r_minus, c1=c1, c2=c2)
    power = np.asarray(total_power_kw, dtype=float)
    return Reward.for_station(station, weights)(StepOutcome(np.asarray(level_m, dtype=float), power))
