"""The toy tank honours the batched-environment contract it documents."""

from __future__ import annotations

import numpy as np

from wetwell.control.ppo.protocol import BatchedEnv, EvalEnv
from wetwell.control.ppo.toy import ToyTankEnv, ToyTankEval


def test_shapes_layout_and_protocol(station):
    env = ToyTankEnv(station, n_envs=4)
    assert isinstance(env, BatchedEnv) and isinstance(ToyTankEval(station), EvalEnv)
    assert env.obs_dim == 1 + 5 + 1 + 5 + 60 == len(env.obs_names) and env.act_dim == station.n_pumps
    obs = env.reset(np.random.default_rng(0))
    assert obs.shape == (4, 72) and obs.dtype == np.float32
    obs, r, term, trunc, info = env.step(np.full((4, 5), 0.5))
    assert r.shape == term.shape == trunc.shape == (4,) and info["final_obs"].shape == (4, 72)


def test_mass_balance_reward_and_auto_reset(station):
    env = ToyTankEnv(station, n_envs=2, c1=1.0, c2=0.4)
    env.reset(np.random.default_rng(1))
    # Pumps off: the level rises by intake·dt/area; in band the reward is R+ = 3 exactly.
    lvl0 = env.get_state()["_level"].copy()
    obs, r, term, trunc, info = env.step(np.zeros((2, 5)))
    inflow = obs[:, env.obs_names.index("inflow_m3h")].astype(float)
    np.testing.assert_allclose(obs[:, 0], lvl0 + inflow * station.step_s / 3600 / 600, rtol=1e-5)
    np.testing.assert_allclose(r, 3.0)
    # All pumps full: power term −0.4·ΣP/P_inst = −0.4; run until the tank empties below the band.
    for _ in range(400):
        obs, r, term, trunc, info = env.step(np.ones((2, 5)))
        if term.any():
            break
    i = int(np.flatnonzero(term)[0])
    assert info["final_obs"][i, 0] < station.levels.band_low_m  # the obs that ended the episode
    assert obs[i, 0] >= station.levels.band_low_m + 1.0 - 1e-6  # and the fresh episode's start
    assert r[i] == -600.0 - 0.4 * info["energy_kwh"][i] / (station.installed_power_kw * station.step_s / 3600)


def test_state_round_trip_continues_identically(station):
    a = ToyTankEnv(station, n_envs=3)
    a.reset(np.random.default_rng(2))
    acts = np.random.default_rng(3).random((30, 3, 5))
    for x in acts[:10]:
        a.step(x)
    b = ToyTankEnv(station, n_envs=3)
    b.set_state(a.get_state())
    for x in acts[10:]:
        oa, ra, *_ = a.step(x)
        ob, rb, *_ = b.step(x)
        np.testing.assert_array_equal(oa, ob)
        np.testing.assert_array_equal(ra, rb)
