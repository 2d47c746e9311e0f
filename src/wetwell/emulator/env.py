"""The environment the controller trains in: the learned emulator over recorded episodes (DIGEST §5, §6).

Three faces of one numpy core (:class:`EmulatorCore`):

* :class:`BatchedWetWellEnv` — ``n_envs`` training slots stepped at once with auto-reset,
  the training hot path (the ``BatchedEnv`` contract of ``wetwell.control.ppo.protocol``);
* :class:`EvalWetWellEnv` — deterministic evaluation over the test episodes (``EvalEnv``);
* :class:`WetWellEnv` — one episode at a time, a Gymnasium ``Env`` registered as
  ``"wetwell/WetWell-v0"`` (its docstring is the spec); ``wetwell.emulator.vector`` adapts the
  batched core to Gymnasium's ``VectorEnv`` for Stable-Baselines3 or RLlib users.

:func:`make_batched_env` and :func:`make_eval_env` build them from an ingest folder and a
fitted emulator folder, as ``wetwell train`` calls them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.alarm import above_alarm, in_band
from wetwell.config import Station
from wetwell.control.base import Observation
from wetwell.control.limits import MotorLimiter, running_of
from wetwell.control.ppo.protocol import EvalStats, PolicyFn
from wetwell.control.shaping import SafetyLimits, SetpointShaper
from wetwell.emulator.episodes import EpisodeBank, load_bank
from wetwell.emulator.model import Emulator, load_emulator
from wetwell.errors import ConfigError
from wetwell.observation import ObsLayout, ObsSource
from wetwell.reward import Reward, RewardWeights, StepOutcome
from wetwell.tariff import PriceBook, price_rows

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
ObsArray = npt.NDArray[np.float32]

ENV_ID = "wetwell/WetWell-v0"


@dataclass(frozen=True)
class EnvConfig:
    """What the environment does beyond the data and the emulator.

    ``reward``: the reward's weights (:class:`wetwell.reward.RewardWeights`; the environment
    binds them to the station as a :class:`wetwell.reward.Reward` unless given one).
    ``terminate_on_alarm``:
    end a training episode when the level leaves the band. ``initial_level``: ``"random"``
    (uniform in ``initial_level_range_m``, default band_low_m + 1 m … alarm_m − 0.5 m) or
    ``"recorded"`` (the record's level at the episode's first step). ``max_episode_steps``:
    cap a training episode at this many steps, starting at a random step of the episode
    (None: whole episodes from their start, as in the paper). ``supervisor``: the deployed
    supervisor's limits (:class:`wetwell.control.safety.SafetyLimits`, e.g. a tag map's
    ``safety:`` block); when given, each step's action is shaped as the supervisor shapes a
    policy's power command (:class:`~wetwell.control.safety.SetpointShaper`: rate limit,
    fixed-speed snap, offline pumps stopped, the two level guards) before the motor limits,
    so the agent trains under what it will run with; None: the action reaches the motor
    limits as it is. A dict of ``SafetyLimits`` fields is accepted too.
    """

    reward: RewardWeights = RewardWeights()
    terminate_on_alarm: bool = True
    initial_level: Literal["random", "recorded"] = "random"
    initial_level_range_m: tuple[float, float] | None = None
    max_episode_steps: int | None = None
    supervisor: SafetyLimits | None = None

    @classmethod
    def from_options(cls, **options: Any) -> EnvConfig:
        """An EnvConfig from flat keyword options: reward weights (``c2=4``) and EnvConfig fields alike."""
        weights = set(RewardWeights.model_fields)
        given = options.pop("reward", None)
        base = given.model_dump() if isinstance(given, RewardWeights) else dict(given or {})
        reward = {**base, **{k: options.pop(k) for k in list(options) if k in weights}}
        sup = options.get("supervisor")
        if isinstance(sup, dict):
            try:
                options["supervisor"] = SafetyLimits.model_validate(sup)
            except ValueError as err:
                raise ConfigError(
                    f"invalid supervisor limits {sup}: {err}; give SafetyLimits fields "
                    "(a tag map's safety: block, wetwell.control.safety)"
                ) from None
        elif sup is not None and not isinstance(sup, SafetyLimits):
            raise ConfigError(
                f"supervisor={sup!r}: expected SafetyLimits or a dict of its fields (a tag map's safety: block)"
            )
        try:
            return cls(reward=RewardWeights.model_validate(reward), **options)
        except TypeError as err:
            raise ConfigError(
                f"unknown environment option ({err}); see EnvConfig in wetwell.emulator.env"
            ) from None
        except ValueError as err:
            raise ConfigError(f"invalid reward weights {reward}: {err}") from None

    def level_range(self, station: Station) -> tuple[float, float]:
        lv = station.levels
        lo, hi = self.initial_level_range_m or (lv.band_low_m + 1.0, lv.alarm_m - 0.5)
        if not lv.bottom_m <= lo <= hi <= lv.overflow_m:
            raise ConfigError(
                f"initial_level_range_m=({lo}, {hi}) must lie within bottom_m {lv.bottom_m} … overflow_m {lv.overflow_m}"
            )
        return float(lo), float(hi)


class EmulatorCore:
    """The state of ``n`` emulated episodes and one vectorised step of all of them.

    State per slot: ``pos`` (flat row of the current step in ``bank``), ``last`` (flat row of
    the episode's last step), ``level_m`` [m] and ``setpoint`` (power drawn last step as a
    fraction of rated [-]). Step ``t`` → ``t+1``: the action (a power set-point per pump in
    [0, 1], offline pumps forced to 0) — shaped by the supervisor first when
    ``config.supervisor`` is set, then masked by the motor limits — is realised as power [kW],
    the emulator gives outflow and the next level, the reward is that of the level reached.
    With a supervisor, ``sent`` holds per slot the set-points sent last step (NaN where a level
    guard held it or at a start: the supervisor's rate limit then starts from the measurement,
    ``setpoint``).
    """

    def __init__(
        self,
        emulator: Emulator,
        bank: EpisodeBank,
        config: EnvConfig,
        n: int,
        reward: Reward | None = None,
        layout: ObsLayout | None = None,
    ) -> None:
        if n < 1:
            raise ConfigError(f"n_envs must be at least 1, got {n}")
        self.emulator, self.bank, self.config = emulator, bank, config
        self.station = emulator.station
        self.reward = reward if reward is not None else Reward.for_station(self.station, config.reward)
        self._counts_starts = bool(self.reward.weights.start_cost)
        self.layout = bank_layout(self.station, bank, layout)
        self.n_envs = n
        self.act_dim = self.station.n_pumps
        self.obs_names = self.layout.names
        self.obs_dim = self.layout.obs_dim
        self._rated_kw = emulator.rated_kw
        self._dt_h = self.station.step_s / 3600.0
        self.level_range_m = config.level_range(self.station)
        self.pos = np.zeros(n, dtype=np.int64)
        self.last = np.zeros(n, dtype=np.int64)
        self.episode = np.zeros(n, dtype=np.int64)
        self.level_m = np.zeros(n)
        self.setpoint = np.zeros((n, self.act_dim))
        # Motor limits mask the agent's set-points as the supervisor does (control/limits.py).
        self.motors = MotorLimiter(self.station, n) if self.station.has_motor_limits else None
        stop = self.station.control.power_stop_frac
        self._hold_frac = np.where(self.station.is_vfd, max(stop, 1e-3), 1.0)
        # The deployed supervisor's shaping of the set-points, before the motor limits (its order).
        sup = config.supervisor
        self.shaper = None if sup is None else SetpointShaper(self.station, sup, n)
        self.sent = np.full((n, self.act_dim), np.nan)
        self._hour, self._prices = bank_time_features(self.station, bank, self.layout, self.reward)

    def start(
        self,
        mask: BoolArray,
        rng: np.random.Generator | None,
        episode: npt.ArrayLike | None = None,
        level_m: npt.ArrayLike | None = None,
    ) -> None:
        """(Re)start the slots in ``mask``: on ``episode`` (indices into the bank) or random ones."""
        k = int(np.count_nonzero(mask))
        if k == 0:
            return
        b, cfg = self.bank, self.config
        if episode is None:
            assert rng is not None
            ep = rng.integers(0, b.n_episodes, size=k)
        else:
            ep = np.broadcast_to(np.asarray(episode, dtype=np.int64), (k,))
        first, length = b.start[ep], b.length[ep]
        if cfg.max_episode_steps is not None and episode is None and rng is not None:
            span = np.minimum(length, cfg.max_episode_steps + 1)
            first = first + rng.integers(0, length - span + 1)
            length = span
        self.episode[mask], self.pos[mask], self.last[mask] = ep, first, first + length - 1
        if level_m is not None:
            self.level_m[mask] = level_m
        elif cfg.initial_level == "recorded":
            self.level_m[mask] = b.level_m[first]
        else:
            assert rng is not None
            self.level_m[mask] = rng.uniform(*self.level_range_m, size=k)
        self.setpoint[mask] = 0.0
        if self.motors is not None:
            self.motors.reset(mask)
        if self.shaper is not None:
            self.shaper.reset(mask)
            self.sent[mask] = np.nan

    def obs(self) -> ObsArray:
        b, p = self.bank, self.pos
        source = ObsSource(
            self.level_m,
            b.online[p],
            b.inflow_m3h[p],
            self.setpoint,
            b.forecast[p],
            None if self._hour is None else self._hour[p],
            None if self._prices is None else self._prices[p],
        )
        out = np.empty((self.n_envs, self.obs_dim), dtype=np.float32)
        self.layout.fill(out, source)
        return out

    def advance(
        self, action: npt.ArrayLike
    ) -> tuple[FloatArray, BoolArray, BoolArray, FloatArray, FloatArray]:
        """Step every slot: (reward, left the band, data ran out, energy [kWh], outflow [m³/h])."""
        b, st = self.bank, self.station
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (self.n_envs, self.act_dim):
            raise ValueError(f"action must have shape ({self.n_envs}, {self.act_dim}), got {a.shape}")
        online = b.online[self.pos]
        if self.shaper is not None:  # what the supervisor sends for the agent's command
            ref = np.where(np.isnan(self.sent), self.setpoint, self.sent)
            a = self.shaper.shape(a, ref, online, self.level_m, b.inflow_m3h[self.pos])
        if self.motors is not None:  # refuse starts that break a limit, hold stops before min run
            want = running_of(a, True, st.is_vfd, st.control.power_stop_frac)
            run, _ = self.motors.enforce(want, online)
            a = np.where(run & ~want, self._hold_frac, np.where(want & ~run, 0.0, a))
        power_kw = self.emulator.power.from_setpoint(a, online, self.level_m)
        if self.motors is not None:
            self.motors.commit(power_kw > 0)
        if self.shaper is not None:
            self.sent = np.where(self.shaper.held[:, None], np.nan, a)
        q_out, h_next = self.emulator.advance(power_kw, self.level_m, b.inflow_m3h[self.pos])
        total_kw = power_kw.sum(axis=1)
        energy_kwh = total_kw * self._dt_h
        started = ((power_kw > 0) & (self.setpoint <= 0)).sum(axis=1) if self._counts_starts else None
        price = None if self._prices is None else self._prices[self.pos, 0]
        r = self.reward(StepOutcome(h_next, total_kw, started, energy_kwh, price))
        left_band = ~in_band(h_next, st.levels)
        self.level_m = h_next
        self.setpoint = power_kw / self._rated_kw
        self.pos = self.pos + 1
        return r, left_band, self.pos >= self.last, energy_kwh, q_out

    def state(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            k: getattr(self, k).copy() for k in ("pos", "last", "episode", "level_m", "setpoint")
        }
        if self.motors is not None:
            out["motors"] = self.motors.state()
        if self.shaper is not None:
            out["supervisor"] = {"sent": self.sent.copy(), "guards": self.shaper.guards.state()}
        return out

    def restore(self, state: dict[str, Any]) -> None:
        for k in ("pos", "last", "episode", "level_m", "setpoint"):
            setattr(self, k, np.array(state[k], copy=True))
        if self.motors is not None and "motors" in state:
            self.motors.restore(state["motors"])
        if self.shaper is not None and "supervisor" in state:
            self.sent = np.array(state["supervisor"]["sent"], copy=True)
            self.shaper.guards.restore(state["supervisor"]["guards"])


class BatchedWetWellEnv:
    """``n_envs`` training episodes of the emulator with auto-reset (``BatchedEnv`` contract).

    Every restart draws a train episode uniformly and, by default, a random initial level
    (``EnvConfig``); ``terminated`` = the level left the band (if ``terminate_on_alarm``),
    ``truncated`` = the episode's data ran out. ``info``: ``final_obs`` (the obs reached before
    any auto-reset), ``energy_kwh`` (n_envs,) [kWh] and ``outflow_m3h`` (n_envs,) [m³/h].
    """

    def __init__(
        self,
        emulator: Emulator,
        bank: EpisodeBank,
        config: EnvConfig,
        n_envs: int,
        seed: int = 0,
        reward: Reward | None = None,
        layout: ObsLayout | None = None,
    ):
        self.core = EmulatorCore(emulator, bank, config, n_envs, reward, layout)
        self.station = emulator.station
        self.supervisor = config.supervisor  # what train.json and policy.json record
        self.reward, self.layout = self.core.reward, self.core.layout
        self.n_envs, self.obs_dim, self.act_dim = n_envs, self.core.obs_dim, self.core.act_dim
        self.obs_names = self.core.obs_names
        self.seed = seed
        self._rng: np.random.Generator | None = None

    def reset(self, rng: np.random.Generator | None = None) -> ObsArray:
        """Start every slot; ``rng`` (default: seeded by ``seed``) draws all later randomness."""
        self._rng = rng if rng is not None else np.random.default_rng(self.seed)
        self.core.start(np.ones(self.n_envs, dtype=bool), self._rng)
        return self.core.obs()

    def step(
        self, action: npt.NDArray[np.floating]
    ) -> tuple[ObsArray, FloatArray, BoolArray, BoolArray, dict[str, Any]]:
        if self._rng is None:
            raise RuntimeError("reset(rng) must be called before step()")
        r, left, ran_out, energy, q_out = self.core.advance(action)
        terminated = left if self.core.config.terminate_on_alarm else np.zeros_like(left)
        truncated = ran_out & ~terminated
        final_obs = self.core.obs()
        done = terminated | truncated
        if done.any():
            self.core.start(done, self._rng)
            obs = self.core.obs()
        else:
            obs = final_obs
        return (
            obs,
            r,
            terminated,
            truncated,
            {"final_obs": final_obs, "energy_kwh": energy, "outflow_m3h": q_out},
        )

    def get_state(self) -> dict[str, Any]:
        if self._rng is None:
            raise RuntimeError("reset(rng) first")
        return {"core": self.core.state(), "rng": self._rng.bit_generator.state}

    def set_state(self, state: dict[str, Any]) -> None:
        rng = np.random.default_rng()
        rng.bit_generator.state = state["rng"]
        self._rng = rng
        self.core.restore(state["core"])


class EvalWetWellEnv:
    """Deterministic evaluation on the test episodes (``EvalEnv`` contract).

    Every test episode runs at once, full length, from its recorded initial level — no
    termination at an alarm. ``EvalStats.alarms`` counts alarm records: steps that end with the
    level above ``levels.alarm_m`` (DIGEST "what the paper leaves open"); ``alarm_events``
    of :meth:`evaluate_detail` counts entries into alarm. Energy [kWh] is the power drawn × step.
    """

    def __init__(
        self,
        emulator: Emulator,
        bank: EpisodeBank,
        config: EnvConfig,
        reward: Reward | None = None,
        layout: ObsLayout | None = None,
    ):
        self.emulator, self.bank = emulator, bank
        self.config = replace(config, terminate_on_alarm=False, initial_level="recorded")
        self.supervisor = config.supervisor  # the training's evaluations see what deployment sees
        self.station = emulator.station
        self.reward = reward if reward is not None else Reward.for_station(self.station, config.reward)
        self.layout = bank_layout(self.station, bank, layout)
        self.obs_names = self.layout.names
        self.obs_dim, self.act_dim = self.layout.obs_dim, self.station.n_pumps

    def evaluate_detail(self, policy: PolicyFn) -> dict[str, Any]:
        """Per-episode figures and totals of one deterministic pass (see :meth:`evaluate`)."""
        n = self.bank.n_episodes
        core = EmulatorCore(self.emulator, self.bank, self.config, n, self.reward, self.layout)
        core.start(np.ones(n, dtype=bool), None, episode=np.arange(n))
        levels = self.station.levels
        alive = core.pos < core.last
        reward_sum, energy, alarms, events, steps = (np.zeros(n) for _ in range(5))
        level_sum, level_sq = np.zeros(n), np.zeros(n)
        was_above = above_alarm(core.level_m, levels)
        while alive.any():
            r, _, ran_out, e, _ = core.advance(np.asarray(policy(core.obs()), dtype=np.float64))
            above = above_alarm(core.level_m, levels)
            w = alive.astype(float)
            reward_sum += w * r
            energy += w * e
            alarms += w * above
            events += w * (above & ~was_above)
            steps += w
            level_sum += w * core.level_m
            level_sq += w * core.level_m**2
            was_above = above
            alive &= ~ran_out
            # Finished slots keep stepping (the batch stays whole) but stay inside their data.
            core.pos = np.minimum(core.pos, core.last)
        mean = level_sum / np.maximum(steps, 1)
        total = max(int(steps.sum()), 1)
        return {
            "reward": float(reward_sum.sum() / total),
            "alarms": float(alarms.sum()),
            "alarm_events": float(events.sum()),
            "energy_kwh": float(energy.sum()),
            "steps": int(steps.sum()),
            "level_mean_m": float(level_sum.sum() / total),
            "level_std_m": float(np.sqrt(max(level_sq.sum() / total - (level_sum.sum() / total) ** 2, 0.0))),
            "per_episode": {
                "episode_id": self.bank.episode_id.tolist(),
                "level_mean_m": mean.tolist(),
                "energy_kwh": energy.tolist(),
                "alarms": alarms.tolist(),
            },
        }

    def evaluate(self, policy: PolicyFn) -> EvalStats:
        """Mean reward per step, alarm records, energy [kWh] and steps over the test episodes."""
        d = self.evaluate_detail(policy)
        return EvalStats(reward=d["reward"], alarms=d["alarms"], energy_kwh=d["energy_kwh"], steps=d["steps"])


class WetWellEnv(gym.Env[ObsArray, ObsArray]):
    """The wet well on the learned emulator, one recorded episode at a time (``"wetwell/WetWell-v0"``).

    A step is one control step (``station.step_s``, 120 s by default) of a recorded episode:
    the recorded intake and pump availability drive the emulated tank (DIGEST §4–§6).

    Observation (``Box``, float32; names in ``obs_names``), for a station with n pumps and
    forecast horizon H:

    ================== ============ ==========================================================
    column              unit         meaning
    ================== ============ ==========================================================
    ``level_m``         [m]          tank level at the start of the step
    ``online1…n``       [0/1]        pump available (not in maintenance) this step
    ``inflow_m3h``      [m³/h]       intake of this step (recorded)
    ``setpoint1…n``     [-]          power each pump drew last step / its rated power
    ``fc_qQ_kK``        [m³/h]       ``forecasts="probabilistic"``: intake forecast, quantile
                                     Q ∈ {25, 50, 75}, K = 1…H steps ahead (3·H columns)
    ``fc_true_kK``      [m³/h]       ``forecasts="perfect"``: the recorded intake K steps ahead
    ================== ============ ==========================================================

    ``forecasts="none"`` has no forecast columns. This is
    :meth:`wetwell.observation.ObsLayout.standard`; ``layout=`` gives another (names, bounds
    and columns all follow it).

    Action (``Box(0, 1, (n,))``, float32): a power set-point per pump as a fraction of rated
    power. Offline pumps are forced to 0; below ``control.power_stop_frac`` a pump stops; a
    fixed-speed pump runs (at rated speed) when its set-point is ≥ 0.5; a running VFD draws the
    set-point clipped to the power range of its speed range at the current level. With
    ``supervisor=`` (``SafetyLimits``) the action is first shaped as the deployed supervisor
    shapes a policy's command (rate limit per step, the level guards; ``EnvConfig``).

    Reward: :class:`wetwell.reward.Reward` of the level reached and the power drawn —
    ``c1·r_level + c2·r_power`` with r_level = R+ inside the band [``levels.band_low_m``,
    ``levels.band_high_m``] else R−, r_power = −ΣP/``installed_power_kw``, less ``start_cost``
    per pump start (weights as keyword options, or ``reward=`` a ``Reward``).

    ``terminated``: the level left the band (when ``terminate_on_alarm``, the default in
    training). ``truncated``: the episode's data ran out. Initial level: random in training
    (``initial_level="random"``), the recorded one with ``initial_level="recorded"``.
    ``reset(options=...)`` accepts ``episode`` (index within the split) and ``level_m``.
    ``info``: ``energy_kwh`` [kWh], ``outflow_m3h`` [m³/h], ``episode_id``.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        data_dir: str | Path | None = None,
        emulator_dir: str | Path | None = None,
        forecasts: str = "probabilistic",
        split: str = "train",
        *,
        emulator: Emulator | None = None,
        bank: EpisodeBank | None = None,
        horizon: int | None = None,
        reward: Reward | None = None,
        layout: ObsLayout | None = None,
        **config: Any,
    ) -> None:
        if emulator is None:
            if emulator_dir is None:
                raise ConfigError(
                    "WetWellEnv needs emulator_dir (a folder `wetwell emulator fit` wrote) or emulator="
                )
            emulator = load_emulator(emulator_dir)
        if bank is None:
            if data_dir is None:
                raise ConfigError("WetWellEnv needs data_dir (an ingest folder) or bank=")
            bank = load_bank(data_dir, emulator.station, forecasts, horizon)
        self.core = EmulatorCore(
            emulator, bank.select(split), EnvConfig.from_options(**config), 1, reward, layout
        )
        self.station = emulator.station
        self.obs_names = self.core.obs_names
        n_p = self.station.n_pumps
        low, high = self.core.layout.bounds
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(0.0, 1.0, (n_p,), dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[ObsArray, dict[str, Any]]:
        super().reset(seed=seed)
        opts = options or {}
        episode = opts.get("episode")
        if episode is not None and not 0 <= int(episode) < self.core.bank.n_episodes:
            raise ConfigError(
                f"options['episode']={episode}: the split has {self.core.bank.n_episodes} episodes"
            )
        self.core.start(np.ones(1, dtype=bool), self.np_random, episode=episode, level_m=opts.get("level_m"))
        return self.core.obs()[0], {"episode_id": int(self.core.bank.episode_id[self.core.episode[0]])}

    def step(self, action: npt.ArrayLike) -> tuple[ObsArray, float, bool, bool, dict[str, Any]]:
        r, left, ran_out, energy, q_out = self.core.advance(
            np.asarray(action, dtype=np.float64).reshape(1, -1)
        )
        terminated = bool(left[0]) and self.core.config.terminate_on_alarm
        truncated = bool(ran_out[0]) and not terminated
        info = {
            "energy_kwh": float(energy[0]),
            "outflow_m3h": float(q_out[0]),
            "episode_id": int(self.core.bank.episode_id[self.core.episode[0]]),
        }
        return self.core.obs()[0], float(r[0]), terminated, truncated, info


def observation_encoder(
    station: Station, forecasts: str, horizon: int
) -> Callable[[Observation], FloatArray]:
    """A controller's :class:`Observation` → this environment's observation vector.

    :meth:`wetwell.observation.ObsLayout.encode` of the standard layout (the service calls this).
    """
    return ObsLayout.standard(station, forecasts, horizon).encode


def bank_time_features(
    station: Station, bank: EpisodeBank, layout: ObsLayout, reward: Reward
) -> tuple[FloatArray | None, FloatArray | None]:
    """Per bank row, the local hour of day [h] and the step prices now and ahead as known then
    (N, P + 1) [currency/kWh] — only what the layout or the reward reads (None otherwise)."""
    cols = layout.slices
    w = reward.weights
    need_clock = "clock" in cols
    need_price = "price" in cols or w.objective == "cost" or bool(w.c_price)
    if not (need_clock or need_price):
        return None, None
    if bank.timestamp_ns is None:
        raise ConfigError(
            "the observation or the reward needs the time of each step; this episode bank has none"
        )
    times = pd.DatetimeIndex(pd.to_datetime(bank.timestamp_ns, unit="ns", utc=True))
    hour = None
    if need_clock:
        local = times.tz_convert(layout.timezone)
        hour = local.hour.to_numpy() + local.minute.to_numpy() / 60.0 + local.second.to_numpy() / 3600.0
    prices = None
    if need_price:
        if station.tariff is None:
            raise ConfigError(
                f"prices in the observation or the reward need a tariff: in station {station.name!r}"
            )
        ahead = cols["price"].stop - cols["price"].start - 1 if "price" in cols else 0
        prices = price_rows(PriceBook.of(station.tariff), times, station.step_s, ahead)
    return hour, prices


def bank_layout(station: Station, bank: EpisodeBank, layout: ObsLayout | None = None) -> ObsLayout:
    """``layout`` (default: the standard one of the bank's variant), checked against the bank's forecasts."""
    out = layout if layout is not None else ObsLayout.standard(station, bank.variant, bank.horizon)
    if out.variant != bank.variant or (out.variant != "none" and out.horizon != bank.horizon):
        raise ConfigError(
            f"observation layout for forecasts={out.variant!r}, H={out.horizon} over an episode bank "
            f"of forecasts={bank.variant!r}, H={bank.horizon}; build both with the same variant"
        )
    return out


def make_batched_env(
    *,
    data_dir: str | Path,
    emulator_dir: str | Path,
    forecasts: str,
    n_envs: int,
    seed: int = 0,
    station: Station | None = None,
    horizon: int | None = None,
    reward: Reward | None = None,
    layout: ObsLayout | None = None,
    **options: Any,
) -> BatchedWetWellEnv:
    """The training environment over the train episodes of ``data_dir``.

    ``options``: :class:`EnvConfig` fields and reward weights (``c2=4``, ``start_cost=0.5``);
    ``reward``: a :class:`~wetwell.reward.Reward` to use instead of the weights'; ``layout``:
    an :class:`~wetwell.observation.ObsLayout` instead of the standard one.
    """
    emulator = load_emulator(emulator_dir, station)
    bank = load_bank(data_dir, emulator.station, forecasts, horizon).select("train")
    config = EnvConfig.from_options(**options)
    return BatchedWetWellEnv(emulator, bank, config, n_envs, seed, reward, layout)


def make_eval_env(
    *,
    data_dir: str | Path,
    emulator_dir: str | Path,
    forecasts: str,
    station: Station | None = None,
    horizon: int | None = None,
    reward: Reward | None = None,
    layout: ObsLayout | None = None,
    **options: Any,
) -> EvalWetWellEnv:
    """The evaluation environment over the test episodes of ``data_dir`` (options as :func:`make_batched_env`)."""
    emulator = load_emulator(emulator_dir, station)
    bank = load_bank(data_dir, emulator.station, forecasts, horizon).select("test")
    return EvalWetWellEnv(emulator, bank, EnvConfig.from_options(**options), reward, layout)


if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="wetwell.emulator.env:WetWellEnv",
        vector_entry_point="wetwell.emulator.vector:WetWellVectorEnv",
    )
