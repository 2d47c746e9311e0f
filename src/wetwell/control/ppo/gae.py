"""Generalised advantage estimation truncated to a window (paper Eq. 6, DIGEST §6).

The paper limits the discounted advantage to T = 20 steps, the forecast horizon: each
collected window of T steps is bootstrapped from the value function at its end, so a
reward more than T steps away never reaches an advantage. With λ = 1 this is the paper's

    Â_t = −V(s_t) + r_t + γ r_{t+1} + … + γ^{T−t−1} r_{T−1} + γ^{T−t} V(s_T);

with λ < 1 it is GAE(γ, λ) (Schulman et al. 2015) cut at the same window end.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating]
BoolArray = npt.NDArray[np.bool_]


def truncated_gae(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: BoolArray,
    episode_end: BoolArray,
    gamma: float,
    lam: float,
) -> tuple[Array, Array]:
    """Advantages and value targets of one window per column.

    Arrays have shape (T, n) — time down, parallel slots across — and one dtype.

    * ``rewards`` r_t [scaled reward units];
    * ``values`` V(s_t);
    * ``next_values`` V(s_{t+1}) of the state reached by step t — the value of the observation
      *before* an auto-reset when an episode ended at t (its ``final_obs``), and V(s_T) at the
      window's last row: the bootstrap;
    * ``terminated`` the episode really ended at t (alarm): no bootstrap, V(s_{t+1}) = 0;
    * ``episode_end`` the episode ended at t for any reason (terminated or truncated): the
      advantage does not run into the next episode.

    The last row always closes the window. Returns ``(advantages, returns)`` with
    returns = advantages + values, the value-function target.
    """
    not_term = 1.0 - terminated.astype(rewards.dtype)
    # Â_t = δ_t + γλ·carry_t·Â_{t+1}; the window's last row carries nothing.
    coef = (gamma * lam) * (1.0 - episode_end.astype(rewards.dtype))
    adv = rewards + gamma * not_term * next_values - values  # δ_t, overwritten by Â_t upward
    for t in range(rewards.shape[0] - 2, -1, -1):  # vectorised over the slots, a loop over time
        adv[t] += coef[t] * adv[t + 1]
    return adv, adv + values
