"""A toy wet well that speaks the batched-environment contract (``protocol.py``).

Not a model of the station — the learned emulator is. It exists so the trainer can be
tested, benchmarked and smoke-run without data, with the real shapes: the standard
observation layout (:meth:`wetwell.observation.ObsLayout.standard`, probabilistic forecasts:
72 numbers for 5 pumps and H = 20) and one [0, 1] set-point per pump. The
physics is a mass balance with outflow linear in each pump's set-point and a little higher
at a higher level (so, as in the paper, a fuller tank lifts more per kWh); the intake is a
daily sinusoid with noise; forecasts are the noise-free sinusoid ± a spread.
Numbers below the station (area, levels, pump ratings, step) come from the ``Station``.

"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from wetwell.alarm import in_band
from wetwell.config import Station
from wetwell.control.ppo.protocol import EvalStats, PolicyFn
from wetwell.observation import QUANTILES, ObsLayout, ObsSource
from wetwell.reward import Reward, StepOutcome, started_pumps

FloatArray = npt.NDArray[np.float64]

_SPREAD = {25: 0.93, 50: 1.0, 75: 1.07}  # forecast quantile / median


class ToyTankEnv:
    """``n_envs`` toy wet wells with auto-reset; see the module docstring.

    Reward: :class:`wetwell.reward.Reward` (``reward``, or built from the weights given as
    keywords, e.g. ``c2=0.4``), charged with ``start_cost`` per pump whose set-point leaves 0.
    An episode terminates when the level leaves the band and is truncated after its length
    (drawn in [min_len, max_len] steps).
    """

    def __init__(
        self,
        station: Station,
        n_envs: int,
        horizon: int = 20,
        min_len: int = 200,
        max_len: int = 1000,
        mean_inflow_m3h: float = 7000.0,
        reward: Reward | None = None,
        layout: ObsLayout | None = None,
        **weights: float,
    ):
        if station.tank.plan_area_m2 is None:
            raise ValueError("the toy env needs a prismatic tank (tank.plan_area_m2)")
        self.station = station
        self.n_envs, self.horizon = n_envs, horizon
        self.act_dim = station.n_pumps
        self.layout = layout if layout is not None else ObsLayout.standard(station, "probabilistic", horizon)
        self.obs_names = self.layout.names
        self.obs_dim = self.layout.obs_dim
        self.reward = reward if reward is not None else Reward.for_station(station, weights)
        self.min_len, self.max_len = min_len, max_len
        self.mean_inflow_m3h = mean_inflow_m3h
        self._rated_kw = np.array([p.rated_power_kw for p in station.pumps])
        # All pumps at full power lift 1.6× the mean intake at the set-point level.
        self._qmax_m3h = 1.6 * mean_inflow_m3h * self._rated_kw / self._rated_kw.sum()
        self._k_steps = np.arange(1, horizon + 1)
        self._rng: np.random.Generator | None = None
        z = np.zeros(n_envs)
        self._level, self._t, self._len, self._phase = z.copy(), z.astype(int), z.astype(int), z.copy()
        self._online = np.ones((n_envs, self.act_dim), dtype=bool)
        self._setpoint = np.zeros((n_envs, self.act_dim))
        self._inflow = z.copy()

    # ------------------------------------------------------------ contract

    def reset(self, rng: np.random.Generator) -> npt.NDArray[np.float32]:
        self._rng = rng
        self._start(np.ones(self.n_envs, dtype=bool))
        return self._obs()

    def step(self, action: npt.NDArray[np.floating]) -> tuple[Any, FloatArray, Any, Any, dict[str, Any]]:
        st = self.station
        a = np.clip(np.asarray(action, dtype=np.float64), 0.0, 1.0) * self._online
        lift = 0.85 + 0.05 * (self._level - st.levels.setpoint_m)  # more m³ per kWh when fuller
        outflow = (a * self._qmax_m3h).sum(axis=1) * lift
        self._t += 1
        assert self._rng is not None
        self._inflow = self._intake(self._t) * (1.0 + 0.05 * self._rng.standard_normal(self.n_envs))
        self._level = self._level + (self._inflow - outflow) * st.step_s / 3600.0 / st.tank.plan_area_m2
        power_kw = (a * self._rated_kw).sum(axis=1)
        energy_kwh = power_kw * st.step_s / 3600.0
        reward = self.reward(StepOutcome(self._level, power_kw, started_pumps(a, self._setpoint), energy_kwh))
        self._setpoint = a
        terminated = ~in_band(self._level, st.levels)
        truncated = (self._t >= self._len) & ~terminated
        final_obs = self._obs()
        done = terminated | truncated
        if done.any():
            self._start(done)
            obs = self._obs()
        else:
            obs = final_obs
        info = {"final_obs": final_obs, "energy_kwh": energy_kwh}
        return obs, reward, terminated, truncated, info

    def get_state(self) -> dict[str, Any]:
        assert self._rng is not None, "reset() first"
        names = ("_level", "_t", "_len", "_phase", "_online", "_setpoint", "_inflow")
        state = {k: getattr(self, k).copy() for k in names}
        state["rng"] = self._rng.bit_generator.state
        return state

    def set_state(self, state: dict[str, Any]) -> None:
        state = dict(state)
        rng = np.random.default_rng()
        rng.bit_generator.state = state.pop("rng")
        self._rng = rng
        for k, v in state.items():
            setattr(self, k, v.copy())

    # ------------------------------------------------------------ internals

    def _intake(self, t: npt.NDArray[np.int_], phase: FloatArray | None = None) -> FloatArray:
        """Noise-free intake [m³/h] at step(s) t (broadcast with ``phase``): a daily sinusoid."""
        day_frac = t * self.station.step_s / 86400.0
        ph = self._phase if phase is None else phase
        return self.mean_inflow_m3h * (1.0 + 0.35 * np.sin(2 * np.pi * day_frac + ph))

    def _start(self, mask: npt.NDArray[np.bool_]) -> None:
        assert self._rng is not None
        rng, n = self._rng, int(mask.sum())
        lv = self.station.levels
        self._level[mask] = rng.uniform(lv.band_low_m + 1.0, lv.alarm_m - 0.7, n)
        self._t[mask] = 0
        self._len[mask] = rng.integers(self.min_len, self.max_len + 1, n)
        self._phase[mask] = rng.uniform(0.0, 2 * np.pi, n)
        online = rng.random((n, self.act_dim)) > 0.05
        self._online[mask] = online
        self._setpoint[mask] = 0.0
        self._inflow[mask] = self._intake(self._t)[mask]

    def _obs(self) -> npt.NDArray[np.float32]:
        fut = self._intake(self._t[:, None] + self._k_steps[None, :], self._phase[:, None])
        fc = np.concatenate([fut * _SPREAD[q] for q in QUANTILES], axis=1)
        source = ObsSource(self._level, self._online, self._inflow, self._setpoint, fc)
        return self.layout.fill(np.empty((self.n_envs, self.obs_dim), dtype=np.float32), source)


class ToyTankEval:
    """Deterministic evaluation on ``n_episodes`` fixed toy episodes of ``length`` steps."""

    def __init__(
        self, station: Station, n_episodes: int = 8, length: int = 300, seed: int = 12345, **kwargs: Any
    ):
        self._env = ToyTankEnv(station, n_episodes, min_len=length, max_len=length, **kwargs)
        self.reward = self._env.reward
        self._seed, self._length = seed, length
        self.obs_dim, self.act_dim, self.obs_names = self._env.obs_dim, self._env.act_dim, self._env.obs_names

    def evaluate(self, policy: PolicyFn) -> EvalStats:
        env = self._env
        obs = env.reset(np.random.default_rng(self._seed))
        alive = np.ones(env.n_envs, dtype=bool)
        reward = alarms = energy = 0.0
        steps = 0
        for _ in range(self._length):
            obs, r, term, trunc, info = env.step(policy(obs))
            reward += float(r[alive].sum())
            alarms += float(term[alive].sum())
            energy += float(info["energy_kwh"][alive].sum())
            steps += int(alive.sum())
            alive &= ~(term | trunc)
            if not alive.any():
                break
        return EvalStats(reward=reward / max(steps, 1), alarms=alarms, energy_kwh=energy, steps=steps)
