"""MPC with the tariff in its plan: it moves pumping to the cheap hours when a price step is ahead."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from wetwell.config import Station, load_station
from wetwell.control.base import Observation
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
    # a run replaying records (observations without prices) feeds them instead: the same moves
    fed = ModelPredictiveController(model, horizon_steps=horizon, replan_every_steps=2)
    fed.price_feed = price_feed(book, t0, st.step_s, horizon)
    runs["fed"] = run_closed_loop(VirtualStation(st), fed, q[:n], online, 6.0, fc)
    cmd = [f"pump{i + 1}_command" for i in range(st.n_pumps)]
    np.testing.assert_array_equal(runs["fed"][cmd].to_numpy(), runs["cost"][cmd].to_numpy())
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


def test_the_evaluation_feeds_each_episode_its_prices():
    """``wetwell evaluate`` replays records (no prices in them): on a station with a tariff its MPC
    scenarios get the prices of each episode's own start, as the service's observation carries them."""
    from wetwell.control.safety import SafetyLimits
    from wetwell.evaluate.scenarios import Supervised, TestEpisode, priced_mpc_factory
    from wetwell.tariff import prices_ahead

    st = two_rate_station()
    mpc = ModelPredictiveController(PhysicsStepModel(st))
    make = priced_mpc_factory(mpc, SafetyLimits(), st)
    n, h = 5, 20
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
        ctl = make(ep, "plant")
        assert isinstance(ctl, Supervised) and ctl.supervisor.primary is mpc
        assert mpc.price_feed is not None
        for k in (0, 3):
            want, _ = prices_ahead(PriceBook.of(st.tariff), t[k], st.step_s, h)
            np.testing.assert_array_equal(mpc.price_feed(k), want)
