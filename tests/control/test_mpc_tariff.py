"""MPC with the tariff in its plan: it moves pumping to the cheap hours when a price step is ahead."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from wetwell.config import Station, load_station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.mpc import ModelPredictiveController
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop
from wetwell.tariff import PriceBook, energy_cost, price_feed


def two_rate_station() -> Station:
    """``default_motors``' tariff (Lisbon, weekdays 07-23 h dear) at 0.05 / 0.25 per kWh, no motor limits."""
    d = load_station("stations/default_motors.yaml").model_dump()
    d["pumps"] = [{**p, "limits": {}} for p in d["pumps"]]
    d["tariff"]["time_of_use"]["default_per_kwh"] = 0.05
    d["tariff"]["time_of_use"]["periods"][0]["price_per_kwh"] = 0.25
    return Station.model_validate(d)


def test_step_weights_share_the_plan_scale():
    w = ModelPredictiveController.step_weights(np.array([0.3, 0.1, 0.2, 0.2]), 4)
    np.testing.assert_allclose(w, [1.5, 0.5, 1.0, 1.0])  # steps 1 … set the scale; now may exceed 1
    np.testing.assert_array_equal(ModelPredictiveController.step_weights(None, 3), [1.0, 1.0, 1.0])


def test_prices_past_their_end_are_held(station):
    mpc = ModelPredictiveController(PhysicsStepModel(station))
    n = station.n_pumps
    obs = Observation(
        0, 6.0, 5000.0, np.ones(n, dtype=bool), np.zeros(n), np.zeros(n), price_per_kwh=np.array([0.1, 0.2])
    )
    np.testing.assert_array_equal(mpc.plan_prices(obs, 4), [0.1, 0.2, 0.2, 0.2])
    assert mpc.plan_prices(replace(obs, price_per_kwh=None), 4) is None
    with pytest.raises(ValueError, match="price_per_kwh"):
        mpc.plan_prices(replace(obs, price_per_kwh=np.array([0.1, np.nan])), 4)


def test_a_price_step_ahead_moves_pumping_to_the_cheap_hour():
    """Monday 05:00-08:20 UTC (Lisbon winter time), dear from 07:00: with the prices it observes
    MPC pumps the well down before the step and lets it fill after, so the same day costs less
    than its energy-only twin's — reckoned here from the plant's energy log and the tariff."""
    st = two_rate_station()
    model = PhysicsStepModel(st)
    horizon, n = 40, 100
    t0 = pd.Timestamp("2024-02-12T05:00Z")
    rng = np.random.default_rng(5)
    q = generate_intake(st.virtual.intake, t0, n + horizon + 1, st.step_s, rng)["inflow_m3h"].to_numpy()
    online = np.ones((n, st.n_pumps), dtype=bool)

    def fc(k: int) -> np.ndarray:
        return q[None, k + 1 : k + horizon + 1]

    book = PriceBook.of(st.tariff)
    starts = t0 + pd.to_timedelta(np.arange(n) * st.step_s, unit="s")
    price = book.step_prices(starts, st.step_s)
    cheap = price < price.max()
    assert cheap[:60].all() and not cheap[60:].any()  # the step lies inside the first plans' horizon
    runs = {}
    for name, feed in (("energy", None), ("cost", price_feed(book, t0, st.step_s, horizon))):
        mpc = ModelPredictiveController(model, horizon_steps=horizon, replan_every_steps=2)
        runs[name] = run_closed_loop(
            VirtualStation(st), mpc, q[:n], online, 6.0, fc, start_utc=t0, price_fn=feed
        )
    e, c = runs["energy"], runs["cost"]
    cost_e, cost_c = energy_cost(e["energy_kwh"], price), energy_cost(c["energy_kwh"], price)
    # the water left at the end is within a few cm for both, so the bills compare like for like
    assert abs(e["level_m"].iloc[-1] - c["level_m"].iloc[-1]) < 0.1
    assert cost_c < 0.98 * cost_e, (cost_c, cost_e)
    assert c["energy_kwh"][cheap].sum() > 1.2 * e["energy_kwh"][cheap].sum()  # pumped ahead of the step
    assert c["level_m"][cheap].min() < st.levels.setpoint_m - 1.0 < e["level_m"][cheap].min()
    assert (c["level_m"] > st.levels.alarm_m).sum() == 0 and (c["level_m"] < st.levels.band_low_m).sum() == 0
    # it pays for the shift in energy: pumping from a lower level lifts higher
    assert c["energy_kwh"].sum() > e["energy_kwh"].sum()


def test_the_evaluation_gives_each_episode_its_prices_over_the_horizon():
    """``wetwell evaluate`` replays records: on a station with a tariff every controller's
    observation carries the prices as published at each step of the episode's own time, as many
    ahead as MPC's forecast horizon (the service's observation carries as many)."""
    from wetwell.evaluate.scenarios import TestEpisode, episode_prices, price_steps_needed, run_episode
    from wetwell.tariff import prices_ahead

    st = two_rate_station()
    n, h = 6, 20
    seen: list[np.ndarray] = []

    class Recorder:
        def reset(self, station):
            pass

        def act(self, obs):
            seen.append(np.asarray(obs.price_per_kwh))
            return PumpCommand(power_frac=np.zeros(st.n_pumps))

    for start in ("2024-02-12T06:00Z", "2024-02-13T22:30Z"):
        t = pd.date_range(start, periods=n, freq=pd.Timedelta(seconds=st.step_s))
        ep = TestEpisode(
            episode_id=0,
            inflow_m3h=np.full(n, 5000.0),
            online=np.ones((n, st.n_pumps), dtype=bool),
            level_m=np.full(n, 6.0),
            power_kw=np.zeros((n, st.n_pumps)),
            outflow_m3h=np.zeros(n),
            timestamp=t,
            forecasts={"perfect": np.full((n, 1, h), 5000.0)},
        )
        ahead = price_steps_needed(st, {}, [ep])
        # with a clean-out window, MPC is shown the window's prices beyond its plan (DST: +1 h)
        extra = 0
        if st.cleanout is not None and st.cleanout.window_h is not None:
            a, b = st.cleanout.window_h
            extra = round(((b - a) % 24 + 1) * 3600 / st.step_s)
        assert ahead == h + extra and price_steps_needed(st, {}) == 0  # without MPC: the policies' need
        no_window = st.model_copy(update={"cleanout": None})
        assert price_steps_needed(no_window, {}, [ep]) == h
        seen.clear()
        run_episode(VirtualStation(st), Recorder(), ep, "perfect", prices=episode_prices(st, ep, ahead))
        assert len(seen) == n - 1
        for k in (0, 3):
            want, _ = prices_ahead(PriceBook.of(st.tariff), t[k], st.step_s, ahead)
            np.testing.assert_array_equal(seen[k], want)
