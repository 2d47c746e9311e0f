"""The environments: the PPO BatchedEnv/EvalEnv contract, Gymnasium's checker, the forecast variants."""

from __future__ import annotations

import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from wetwell.control.ppo.protocol import BatchedEnv, EvalEnv
from wetwell.emulator.env import ENV_ID, WetWellEnv, make_batched_env, make_eval_env
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.reward import reward
from wetwell.errors import ConfigError, DataError


def _batched(fitted, forecasts="probabilistic", n_envs=8, **kw):
    return make_batched_env(
        data_dir=fitted.data_dir,
        emulator_dir=fitted.model_dir,
        forecasts=forecasts,
        n_envs=n_envs,
        seed=0,
        r_plus=3.0,
        r_minus=-600.0,
        c1=1.0,
        c2=0.4,
        **kw,
    )


def test_reward_by_hand(station):
    # In band at 0 kW: R+; in band at full power: 3 − 0.4; out of band: −600 − 0.4·0.5.
    r = reward(np.array([6.0, 6.0, 7.3, 2.9]), np.array([0.0, 550.0, 275.0, 0.0]), station)
    np.testing.assert_allclose(r, [3.0, 3.0 - 0.4, -600.0 - 0.2, -600.0])


def test_batched_env_contract_and_layout(fitted):
    env = _batched(fitted)
    assert isinstance(env, BatchedEnv)
    assert env.act_dim == 5 and env.obs_dim == 1 + 5 + 1 + 5 + 60 == len(env.obs_names)
    assert env.obs_names[:2] == ("level_m", "online1") and env.obs_names[-1] == "fc_q75_k20"
    obs = env.reset(np.random.default_rng(0))
    assert obs.shape == (8, 72) and obs.dtype == np.float32
    lo, hi = env.core.level_range_m
    assert np.all((obs[:, 0] >= lo) & (obs[:, 0] <= hi))
    obs2, r, term, trunc, info = env.step(np.full((8, 5), 0.5, dtype=np.float32))
    assert r.dtype == np.float64 and term.dtype == bool and trunc.dtype == bool
    assert info["energy_kwh"].shape == (8,) and np.all(info["energy_kwh"] > 0)
    # The set-point columns report the power drawn, as a fraction of rated.
    assert np.allclose(obs2[:, 7:12].sum(axis=1) * 110.0 * 120 / 3600, info["energy_kwh"], rtol=1e-5)


def test_start_cost_is_charged_once_per_pump_start(fitted):
    """``start_cost`` is subtracted for each pump that draws power after a step without, and only then."""
    free, priced = _batched(fitted, start_cost=0.0), _batched(fitted, start_cost=0.7)
    for env in (free, priced):
        env.reset(np.random.default_rng(3))
    a = np.zeros((8, 5), dtype=np.float32)
    a[:, :2] = 0.6  # two pumps start from rest (a fresh slot starts with every pump stopped)
    a[:4, 2] = 0.6  # and a third in half of the slots
    online = free.core.bank.online[free.core.pos].astype(bool)
    _, r0, d0, e0, _ = free.step(a)
    _, r1, *_ = priced.step(a)
    started = ((a >= fitted.station.control.power_stop_frac) & online).sum(axis=1)  # the pump runs
    assert started.max() >= 2
    np.testing.assert_allclose(r0 - r1, 0.7 * started, atol=1e-9)
    # The same pumps kept running: no new start, no charge (slots that auto-reset excepted).
    _, r0, t0, u0, _ = free.step(a)
    _, r1, t1, u1, _ = priced.step(a)
    kept = ~(t0 | u0 | d0 | e0)
    assert kept.any()
    np.testing.assert_allclose((r0 - r1)[kept], 0.0, atol=1e-9)


def test_alarm_terminates_and_auto_resets(fitted):
    env = _batched(fitted, forecasts="none", n_envs=4, initial_level_range_m=(7.1, 7.15))
    env.reset(np.random.default_rng(1))
    obs, r, term, trunc, info = env.step(np.zeros((4, 5), dtype=np.float32))  # no pumping from 7.1 m
    for _ in range(30):
        if term.any():
            break
        obs, r, term, trunc, info = env.step(np.zeros((4, 5), dtype=np.float32))
    assert term.any() and not (term & trunc).any()
    final = info["final_obs"][term]
    assert np.all(final[:, 0] > fitted.station.levels.band_high_m)  # the obs reached, before the reset
    assert np.all(obs[term, 0] <= 7.15)  # the first obs of the next episode
    assert np.all(r[term] < -500)


def test_truncation_at_the_end_of_the_data(fitted):
    env = _batched(fitted, forecasts="none", n_envs=2, max_episode_steps=5, terminate_on_alarm=False)
    env.reset(np.random.default_rng(2))
    truncs = [env.step(np.full((2, 5), 0.4, dtype=np.float32))[3] for _ in range(5)]
    assert not any(t.any() for t in truncs[:4]) and truncs[4].all()


def test_state_round_trip_is_bit_identical(fitted):
    env = _batched(fitted, n_envs=6, max_episode_steps=40)
    env.reset(np.random.default_rng(3))
    rng = np.random.default_rng(4)
    acts = rng.random((120, 6, 5)).astype(np.float32)
    for a in acts[:30]:
        env.step(a)
    state = pickle.loads(pickle.dumps(env.get_state()))
    first = [env.step(a) for a in acts[30:]]
    env.set_state(state)
    again = [env.step(a) for a in acts[30:]]
    for x, y in zip(first, again, strict=True):
        np.testing.assert_array_equal(x[0], y[0])
        np.testing.assert_array_equal(x[1], y[1])
        np.testing.assert_array_equal(x[2] | x[3], y[2] | y[3])


def test_eval_env_is_deterministic_and_counts_alarm_records(fitted):
    ev = make_eval_env(
        data_dir=fitted.data_dir,
        emulator_dir=fitted.model_dir,
        forecasts="perfect",
        r_plus=3.0,
        r_minus=-600.0,
        c1=1.0,
        c2=0.4,
    )
    assert isinstance(ev, EvalEnv)
    bank = load_bank(fitted.data_dir, fitted.station, "none").select("test")
    full = int((bank.length - 1).sum())
    idle = ev.evaluate(lambda o: np.zeros((o.shape[0], 5)))
    assert idle.steps == full and idle.energy_kwh == 0.0
    assert idle.alarms > 0.5 * full  # nothing pumped: the tank fills and stays above the alarm level
    busy = ev.evaluate(lambda o: np.full((o.shape[0], 5), 0.8))
    assert busy == ev.evaluate(lambda o: np.full((o.shape[0], 5), 0.8))
    assert busy.steps == full and busy.energy_kwh > 0 and busy.alarms < idle.alarms
    assert busy.reward > idle.reward


def test_forecast_variants(fitted):
    env = WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="perfect", initial_level="recorded")
    obs, info = env.reset(seed=0, options={"episode": 0})
    bank = env.core.bank
    s = bank.start[0]
    np.testing.assert_allclose(
        obs[-20:], bank.inflow_m3h[s + 1 : s + 21], rtol=1e-6
    )  # the future intake itself
    assert obs[0] == pytest.approx(bank.level_m[s], abs=1e-5)
    prob = WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="probabilistic")
    o, _ = prob.reset(seed=0, options={"episode": 0})
    fc = o[-60:].reshape(3, 20)
    assert np.all(fc[0] < fc[2])  # q25 below q75
    none = WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="none")
    assert none.observation_space.shape == (12,)
    with pytest.raises(ConfigError, match="forecasts"):
        WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="oracle")


def test_missing_forecasts_file_is_a_data_error(fitted, tmp_path):
    for name in ("episodes.parquet", "episodes.json"):
        (tmp_path / name).write_bytes((fitted.data_dir / name).read_bytes())
    with pytest.raises(DataError, match="wetwell forecast fit"):
        load_bank(tmp_path, fitted.station, "probabilistic")
    assert load_bank(tmp_path, fitted.station, "perfect").forecast.shape[1] == 20


def test_gymnasium_check_env_and_registration(fitted):
    env = WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="probabilistic")
    check_env(env, skip_render_check=True)
    made = gym.make(ENV_ID, data_dir=fitted.data_dir, emulator_dir=fitted.model_dir, forecasts="none")
    obs, _ = made.reset(seed=5)
    assert made.observation_space.contains(obs)
    obs, r, term, trunc, info = made.step(made.action_space.sample())
    assert isinstance(r, float) and "energy_kwh" in info


def test_vector_env_adapter(fitted):
    vec = gym.make_vec(
        ENV_ID,
        num_envs=3,
        vectorization_mode="vector_entry_point",
        data_dir=fitted.data_dir,
        emulator_dir=fitted.model_dir,
        forecasts="none",
        initial_level_range_m=(7.1, 7.15),
    )
    obs, _ = vec.reset(seed=0)
    assert obs.shape == (3, 12) and vec.observation_space.contains(obs)
    for _ in range(40):
        obs, r, term, trunc, infos = vec.step(np.zeros((3, 5), dtype=np.float32))
        if term.any():
            break
    assert term.any()
    i = int(np.flatnonzero(term)[0])
    assert infos["_final_obs"][i] and infos["final_obs"][i][0] > 7.2


def test_a_new_reward_term_touches_only_the_reward(fitted):
    """A dummy term added in a Reward subclass reaches the env's reward, and nothing else changes."""
    import dataclasses

    from wetwell.reward import Reward

    class WithDummy(Reward):
        def terms(self, step):
            out = super().terms(step)
            out["dummy"] = -0.01 * step.level_m
            return out

    plain = _batched(fitted, n_envs=4)
    dummy = WithDummy(**{f.name: getattr(plain.reward, f.name) for f in dataclasses.fields(Reward)})
    extra = _batched(fitted, n_envs=4, reward=dummy)
    a = np.full((4, 5), 0.5, dtype=np.float32)
    for env in (plain, extra):
        env.reset(np.random.default_rng(5))
    for _ in range(3):
        o0, r0, *_, i0 = plain.step(a)
        o1, r1, *_, i1 = extra.step(a)
        np.testing.assert_array_equal(o0, o1)
        np.testing.assert_allclose(r1 - r0, -0.01 * i0["final_obs"][:, 0], rtol=1e-5)


def test_a_new_observation_feature_touches_only_the_layout(fitted):
    """A dummy feature added to the ObsLayout reaches the batched env, the Gym space and the encoder."""
    from wetwell.control.base import Observation
    from wetwell.observation import Feature, ObsLayout

    st = fitted.station
    base = ObsLayout.standard(st, "perfect", 20)
    level_cm = Feature("level_cm", ("level_cm",), 0.0, 1000.0, lambda s: 100.0 * s.level_m[:, None])
    layout = base.with_feature(level_cm)
    env = _batched(fitted, forecasts="perfect", n_envs=3, layout=layout)
    obs = env.reset(np.random.default_rng(0))
    assert env.obs_names == (*base.names, "level_cm") and obs.shape == (3, base.obs_dim + 1)
    np.testing.assert_allclose(obs[:, -1], 100.0 * obs[:, 0], rtol=1e-6)
    obs, *_ = env.step(np.full((3, 5), 0.5, dtype=np.float32))
    gym_env = WetWellEnv(fitted.data_dir, fitted.model_dir, forecasts="perfect", layout=layout)
    assert gym_env.observation_space.shape == (base.obs_dim + 1,)
    assert gym_env.observation_space.high[-1] == 1000.0 and gym_env.obs_names[-1] == "level_cm"
    # A controller's Observation of the same state encodes to the batched env's row.
    core, p = env.core, int(env.core.pos[0])
    o = Observation(
        step=0,
        level_m=float(core.level_m[0]),
        inflow_m3h=float(core.bank.inflow_m3h[p]),
        online=core.bank.online[p],
        power_kw=core.setpoint[0] * np.array([pump.rated_power_kw for pump in st.pumps]),
        freq_hz=np.zeros(5),
        forecast_m3h=core.bank.forecast[p].reshape(1, -1),
    )
    np.testing.assert_allclose(layout.encode(o), obs[0], rtol=1e-5)
    # A layout for another forecast variant than the bank's is refused.
    with pytest.raises(ConfigError, match="observation layout"):
        _batched(fitted, forecasts="none", n_envs=3, layout=layout)


def test_motor_limits_mask_the_agent_in_training(fitted):
    """A chattering agent in the batched env: the pumps' on/off log breaks no motor limit."""
    from wetwell.control.limits import violations

    limits = {"max_starts_per_hour": 4, "min_run_s": 600, "min_rest_s": 480}
    st = fitted.station.model_copy(
        update={
            "pumps": [
                p.model_copy(update={"limits": p.limits.model_copy(update=limits)})
                for p in fitted.station.pumps
            ]
        }
    )
    env = _batched(
        fitted, forecasts="none", n_envs=4, station=st, terminate_on_alarm=False, max_episode_steps=150
    )
    free = _batched(fitted, forecasts="none", n_envs=4, terminate_on_alarm=False, max_episode_steps=150)
    rng = np.random.default_rng(9)
    logs = {id(e): [] for e in (env, free)}
    for e in (env, free):
        e.reset(np.random.default_rng(5))
    acts = np.where(rng.random((140, 4, 5)) < 0.5, 0.0, 0.7).astype(np.float32)
    for a in acts:
        for e in (env, free):
            online = e.core.bank.online[e.core.pos].copy()
            e.step(a)
            logs[id(e)].append((e.core.setpoint > 0, online))
    for e, want_zero in ((env, True), (free, False)):
        run = np.array([x for x, _ in logs[id(e)]])
        on = np.array([o for _, o in logs[id(e)]])
        total = sum(sum(violations(st, run[:, s], on[:, s]).values()) for s in range(4))
        assert (total == 0) if want_zero else (total > 20), total


def test_prices_and_clock_reach_the_agent_and_the_cost_reward(fitted):
    """The bank's timestamps give each step its local hour and its known prices; the cost
    objective prices the power term with them."""
    import pandas as pd

    from wetwell.config import load_station
    from wetwell.observation import ObsLayout
    from wetwell.tariff import PriceBook, price_rows

    st = fitted.station.model_copy(update={"tariff": load_station("stations/default_motors.yaml").tariff})
    layout = ObsLayout.standard(st, "none", 0, clock=True, price_steps=3)
    kw = {"forecasts": "none", "n_envs": 4, "station": st, "layout": layout, "terminate_on_alarm": False}
    cost, energy = _batched(fitted, objective="cost", **kw), _batched(fitted, **kw)
    obs = cost.reset(np.random.default_rng(6))
    energy.reset(np.random.default_rng(6))
    rows = cost.core.pos
    times = pd.to_datetime(cost.core.bank.timestamp_ns[rows], unit="ns", utc=True)
    want = price_rows(PriceBook.of(st.tariff), times, st.step_s, 3)
    np.testing.assert_allclose(obs[:, layout.slices["price"]], want, rtol=1e-6)
    hour = times.tz_convert("Europe/Lisbon").hour + times.tz_convert("Europe/Lisbon").minute / 60
    np.testing.assert_allclose(obs[:, layout.slices["clock"]][:, 0], np.sin(2 * np.pi * hour / 24), atol=1e-6)
    a = np.full((4, 5), 0.6, dtype=np.float32)
    _, r_cost, *_, info = cost.step(a)
    _, r_energy, *_ = energy.step(a)
    ref = cost.core.reward.price_ref_per_kwh
    total_kw = info["energy_kwh"] / (st.step_s / 3600)
    np.testing.assert_allclose(
        r_energy - r_cost, 0.4 * total_kw / st.installed_power_kw * (want[:, 0] / ref - 1), atol=1e-9
    )
