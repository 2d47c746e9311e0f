"""Model-predictive control against the optimum it is built from, and on a constant intake."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.control.base import Observation
from wetwell.control.mpc import ModelPredictiveController
from wetwell.control.optimum import OptimumController, PerfectInformationOptimum, assign_online
from wetwell.control.rules import RuleController
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop


@pytest.fixture(scope="module")
def model(station):
    return PhysicsStepModel(station)


@pytest.fixture(scope="module")
def storm_hours(station):
    """Two hours of intake that rise into a storm, so the plan has to act."""
    n = 60
    rng = np.random.default_rng(3)
    q = generate_intake(station.virtual.intake, "2024-01-20", n, station.step_s, rng)["inflow_m3h"].to_numpy()
    q = q + np.linspace(0.0, 6000.0, n)
    return q, np.ones((n, station.n_pumps), dtype=bool)


def test_perfect_forecast_and_whole_horizon_is_the_optimum(station, model, storm_hours):
    """With the rest of the episode known and no terminal price, re-planning every step gives
    the optimum's own decisions: the same trajectory to the last bit."""
    q, online = storm_hours
    level0 = 6.6
    mpc = ModelPredictiveController(model, terminal_kwh_per_m3=0.0)
    dp = PerfectInformationOptimum(model, mpc.dp.level_step_m, mpc.dp.power_levels)
    opt = OptimumController(dp, q, online, level0)
    ref = run_closed_loop(VirtualStation(station), opt, q, online, level0)
    got = run_closed_loop(VirtualStation(station), mpc, q, online, level0, lambda k: q[None, k + 1 :])
    np.testing.assert_array_equal(got["level_m"].to_numpy(), ref["level_m"].to_numpy())
    np.testing.assert_array_equal(got["energy_kwh"].to_numpy(), ref["energy_kwh"].to_numpy())
    assert ref["energy_kwh"].sum() > 0 and ref["level_m"].max() > level0


def specific_energy_by_level(model, levels, inflow_m3h):
    """Least kWh/m³ at each level over the actions that can hold that level (outflow ≥ intake)."""
    st = model.station
    opt = PerfectInformationOptimum(model)
    online = np.ones(st.n_pumps, dtype=bool)
    frac, feasible = assign_online(opt.spec, st.is_vfd, online)
    q, p = model.outflow_power(levels, frac, online)
    ok = (q >= inflow_m3h) & (q > 1e-6) & feasible[None, :]
    spec = np.where(ok, p / np.maximum(q, 1e-9), np.inf)
    return spec.min(axis=1)


def test_constant_intake_settles_where_pumping_is_cheapest(station, model):
    q_in = 7000.0
    n = 240
    q = np.full(n, q_in)
    online = np.ones((n, station.n_pumps), dtype=bool)
    mpc = ModelPredictiveController(model, horizon_steps=20)
    traj = run_closed_loop(VirtualStation(station), mpc, q, online, 6.0, lambda k: q[None, k + 1 : k + 21])
    lv = station.levels
    band = np.linspace(lv.band_low_m, lv.alarm_m - mpc.dp.alarm_margin_m, 60)
    best = float(band[np.argmin(specific_energy_by_level(model, band, q_in))])
    held = traj["level_m"].to_numpy()[-90:]
    assert abs(held.mean() - best) < 0.15, (held.mean(), best)
    assert held.max() <= lv.alarm_m  # and it never takes an alarm record for it
    # the price of the water left keeps it from simply filling: it pumps what comes in
    assert traj["outflow_m3h"].to_numpy()[-90:].mean() == pytest.approx(q_in, rel=0.05)


def test_forecast_rows_and_horizon(station, model):
    obs = Observation(
        step=0,
        level_m=6.0,
        inflow_m3h=100.0,
        online=np.ones(station.n_pumps, dtype=bool),
        power_kw=np.zeros(station.n_pumps),
        freq_hz=np.zeros(station.n_pumps),
        forecast_m3h=np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]),
    )
    s = ModelPredictiveController(model, uncertainty="scenarios").intake_scenarios(obs)
    np.testing.assert_array_equal(s, [[100, 1, 2], [100, 3, 4], [100, 5, 6]])
    up = ModelPredictiveController(model, horizon_steps=5, uncertainty="upper").intake_scenarios(obs)
    np.testing.assert_array_equal(up, [[100, 5, 6, 6, 6]])  # the last lead held beyond the forecast
    med = ModelPredictiveController(model, uncertainty="median").intake_scenarios(obs)
    np.testing.assert_array_equal(med, [[100, 3, 4]])
    none = ModelPredictiveController(model, horizon_steps=3).intake_scenarios(
        Observation(**{**obs.__dict__, "forecast_m3h": None})
    )
    np.testing.assert_array_equal(none, [[100, 100, 100]])  # persistence without a forecast
    with pytest.raises(ValueError, match="uncertainty"):
        ModelPredictiveController(model, uncertainty="mean")  # type: ignore[arg-type]


def test_terminal_price_is_the_cheapest_pumping(station, model):
    mpc = ModelPredictiveController(model)
    top = station.levels.alarm_m - mpc.dp.alarm_margin_m
    spec = specific_energy_by_level(model, np.array([top]), 0.0)[0]
    assert mpc.terminal_kwh_per_m3 == pytest.approx(spec)
    assert 0.005 < mpc.terminal_kwh_per_m3 < 0.2  # kWh/m³ of a sewage lift of ~10 m
    value = mpc.terminal_value_kwh()
    assert value[0] == 0 and np.all(np.diff(value) >= 0)


def test_uniform_grid_interpolation_is_np_interp(model):
    dp = PerfectInformationOptimum(model)
    rng = np.random.default_rng(0)
    value = np.cumsum(rng.random(dp.levels_m.size))
    x = rng.uniform(dp.levels_m[0] - 1.0, dp.levels_m[-1] + 1.0, size=(50, 7))
    x[0, :3] = dp.levels_m[[0, -1, 5]]  # grid points and both ends
    np.testing.assert_allclose(dp.interp_value(x, value), np.interp(x, dp.levels_m, value), rtol=1e-12)


def test_a_price_per_start_cuts_starts(station, model):
    """A day of intake: MPC starts pumps far more often than the rules unless starts cost."""
    n = 360
    rng = np.random.default_rng(5)
    q = generate_intake(station.virtual.intake, "2024-02-11", n + 21, station.step_s, rng)["inflow_m3h"]
    q = q.to_numpy()
    online = np.ones((n, station.n_pumps), dtype=bool)
    runs = {}
    for price in (0.0, 5.0):
        mpc = ModelPredictiveController(model, replan_every_steps=5, start_cost_kwh=price)
        runs[price] = run_closed_loop(
            VirtualStation(station), mpc, q[:n], online, 6.0, lambda k: q[None, k + 1 : k + 21]
        )
    free, priced = runs[0.0], runs[5.0]
    assert priced["starts"].sum() < 0.5 * free["starts"].sum()
    assert (priced["level_m"] > station.levels.alarm_m).sum() == 0
    rules = run_closed_loop(VirtualStation(station), RuleController(), q[:n], online, 6.0)
    assert free["energy_kwh"].sum() < priced["energy_kwh"].sum() < rules["energy_kwh"].sum()
