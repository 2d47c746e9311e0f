"""A Gymnasium ``VectorEnv`` over the batched emulator, for Stable-Baselines3 / RLlib / CleanRL users.

Same-step auto-reset (``AutoresetMode.SAME_STEP``): when a slot's episode ends, the returned
observation is the first of its next episode and ``infos["final_obs"]`` (object array,
mask ``infos["_final_obs"]``) holds the observation the step reached. ``infos["energy_kwh"]``
[kWh] per slot. The spec of observations, actions and reward is that of
:class:`wetwell.emulator.env.WetWellEnv`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from wetwell.emulator.env import BatchedWetWellEnv, EnvConfig, WetWellEnv
from wetwell.emulator.episodes import EpisodeBank, load_bank
from wetwell.emulator.model import Emulator, load_emulator

ObsArray = npt.NDArray[np.float32]


class WetWellVectorEnv(VectorEnv[ObsArray, ObsArray, ObsArray]):
    """``num_envs`` train episodes stepped at once in numpy (``gym.make_vec("wetwell/WetWell-v0", ...)``)."""

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        data_dir: str | Path | None = None,
        emulator_dir: str | Path | None = None,
        forecasts: str = "probabilistic",
        *,
        emulator: Emulator | None = None,
        bank: EpisodeBank | None = None,
        horizon: int | None = None,
        **config: Any,
    ) -> None:
        emu = emulator if emulator is not None else load_emulator(emulator_dir)  # type: ignore[arg-type]
        b = bank if bank is not None else load_bank(data_dir, emu.station, forecasts, horizon)  # type: ignore[arg-type]
        single = WetWellEnv(emulator=emu, bank=b, **config)
        self.batched = BatchedWetWellEnv(emu, b.select("train"), EnvConfig.from_options(**config), num_envs)
        self.num_envs = num_envs
        self.single_observation_space = single.observation_space
        self.single_action_space = single.action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.obs_names = self.batched.obs_names

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsArray, dict[str, Any]]:
        super().reset(seed=seed)
        return self.batched.reset(self.np_random), {}

    def step(self, actions: npt.ArrayLike) -> tuple[ObsArray, Any, Any, Any, dict[str, Any]]:
        obs, reward, term, trunc, info = self.batched.step(np.asarray(actions))
        done = term | trunc
        final = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done):
            final[i] = info["final_obs"][i]
        infos = {
            "energy_kwh": info["energy_kwh"],
            "_energy_kwh": np.ones(self.num_envs, dtype=bool),
            "final_obs": final,
            "_final_obs": done,
        }
        return obs, reward, term, trunc, infos
