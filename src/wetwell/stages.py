"""The stage chain's shared steps, written once for ``wetwell train``, the demo and sweep jobs.

* :func:`build_envs` — the training and evaluation environments of one PPO run: the toy tank,
  or the learned emulator over an ingest folder, with the run's reward bound to the station.

It sits above ``control/`` and ``emulator/`` (it imports both), so neither has to import
the other.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from wetwell.config import Station, default_station_path, load_station
from wetwell.control.ppo.protocol import BatchedEnv, EvalEnv
from wetwell.control.ppo.train import PPOConfig
from wetwell.errors import ConfigError
from wetwell.reward import Reward


def build_envs(
    cfg: PPOConfig,
    *,
    toy: bool = False,
    station: Station | None = None,
    data_dir: str | Path | None = None,
    emulator_dir: str | Path | None = None,
    forecasts: str = "probabilistic",
    horizon: int | None = None,
    **env_options: Any,
) -> tuple[BatchedEnv, EvalEnv]:
    """The training env (``cfg.n_envs`` slots, seeded by ``cfg.seed``) and the evaluation env of one run.

    ``toy``: :class:`~wetwell.control.ppo.toy.ToyTankEnv` / ``ToyTankEval`` on ``station``
    (default: the built-in one). Otherwise the learned emulator of ``emulator_dir`` over the
    episodes of ``data_dir`` with the ``forecasts`` variant; ``env_options`` are
    :class:`~wetwell.emulator.env.EnvConfig` fields. Both envs pay ``cfg.reward``.
    """
    if toy:
        from wetwell.control.ppo.toy import ToyTankEnv, ToyTankEval

        st = station if station is not None else load_station(default_station_path())
        reward = Reward.for_station(st, cfg.reward)
        env = ToyTankEnv(st, cfg.n_envs, horizon=cfg.gae_horizon, reward=reward)
        return env, ToyTankEval(st, horizon=cfg.gae_horizon, reward=reward)
    from wetwell.emulator.env import make_batched_env, make_eval_env

    if data_dir is None or emulator_dir is None:
        raise ConfigError("give --data DIR and --emulator MODEL_DIR (or --toy for the toy tank)")
    common: dict[str, Any] = dict(
        data_dir=data_dir,
        emulator_dir=emulator_dir,
        forecasts=forecasts,
        station=station,
        horizon=horizon,
        **cfg.reward.model_dump(),
        **env_options,
    )
    return make_batched_env(n_envs=cfg.n_envs, seed=cfg.seed, **common), make_eval_env(**common)
