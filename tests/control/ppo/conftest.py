"""Shared fixtures: the default station and small environments that speak the PPO contract."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from wetwell.config import Station, default_station_path, load_station, station_from_dict

sys.path.insert(0, str(Path(__file__).parent))  # torch_ref.py, the tests' torch reference


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(default_station_path())


@pytest.fixture(scope="session")
def one_pump_station() -> Station:
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["pumps"] = data["pumps"][:1]
    data["name"] = "one-pump"
    return station_from_dict(data)


class TrackingEnv:
    """A 1-D target-tracking task: observe a target in [0.15, 0.85], act a in [0, 1].

    One-step episodes; raw reward −600·(a − target)² so that reward/600 is the squared error.
    The optimum mean action is the target itself.
    """

    obs_names = ("target",)
    obs_dim, act_dim = 1, 1

    def __init__(self, station: Station, n_envs: int):
        self.station, self.n_envs = station, n_envs
        self._rng: np.random.Generator | None = None
        self._target = np.zeros(n_envs)

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        self._rng = rng
        self._target = rng.uniform(0.15, 0.85, self.n_envs)
        return self._target[:, None].astype(np.float32)

    def step(self, action: np.ndarray) -> tuple[Any, ...]:
        assert self._rng is not None
        reward = -600.0 * (action[:, 0] - self._target) ** 2
        final = self._target[:, None].astype(np.float32)
        self._target = self._rng.uniform(0.15, 0.85, self.n_envs)
        done = np.ones(self.n_envs, dtype=bool)
        return self._target[:, None].astype(np.float32), reward, done, ~done, {"final_obs": final}

    def get_state(self) -> Any:
        assert self._rng is not None
        return {"rng": self._rng.bit_generator.state, "target": self._target.copy()}

    def set_state(self, state: Any) -> None:
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = state["rng"]
        self._target = state["target"].copy()


@pytest.fixture
def tracking_env_cls() -> type[TrackingEnv]:
    return TrackingEnv
