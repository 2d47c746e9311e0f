"""The constrained optimum: brute force on a tiny case, no limits = the unconstrained DP, and a
closed-loop day that breaks no motor limit."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.config import Station, load_station
from wetwell.control.constrained import ConstrainedOptimum, ConstrainedOptimumController, hold_steps
from wetwell.control.limits import violations
from wetwell.control.optimum import OptimumController, PerfectInformationOptimum, assign_online
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop


def _limited(**limits: float) -> Station:
    base = load_station("stations/default.yaml").model_dump()
    base["pumps"] = [{**p, "limits": limits} for p in base["pumps"]]
    return Station.model_validate(base)


def test_hold_steps_from_the_limits():
    assert hold_steps(load_station("stations/default.yaml")) == 1
    motors = load_station("stations/default_motors.yaml")  # 10 min run/rest at 2 min; 6/h; 100/day
    assert hold_steps(motors) == 5
    assert hold_steps(_limited(max_starts_per_hour=2)) == 8  # starts ≥ 30 min apart: 2 × 8 × 2 min ≥ 30
    assert hold_steps(_limited(max_starts_per_day=24)) == 15


def brute_force(opt: ConstrainedOptimum, inflow, level0, weights):
    """Exact minimum over every action sequence whose combination changes ≥ hold steps apart
    (the first change free), on the exact levels (no grid)."""
    model, st = opt.model, opt.station
    online = np.ones(st.n_pumps, dtype=bool)
    frac, feasible = assign_online(opt.spec, st.is_vfd, online, st.pump_types)
    acts = np.flatnonzero(feasible)
    combo = opt.combo[acts]
    levels, cost = np.array([level0]), np.zeros(1)
    last = np.full(1, -1)  # combination of the branch
    held = np.full(1, opt.hold)  # steps held (free at the start)
    dt_h = st.step_s / 3600
    for t, q_in in enumerate(inflow):
        q, p = model.outflow_power(levels, frac[acts], online)
        nxt = model.next_level(np.broadcast_to(levels[:, None], q.shape), q_in, q)
        c = cost[:, None] + weights[t] * p * dt_h + opt.alarm_cost_kwh * opt._out_of_band(nxt)
        change = combo[None, :] != last[:, None]
        allowed = ~change | (held[:, None] >= opt.hold) | (last[:, None] < 0)
        c = np.where(allowed, c, np.inf)
        new_held = np.where(change, 1, held[:, None] + 1)
        levels, cost = nxt.ravel(), c.ravel()
        last = np.broadcast_to(combo[None, :], c.shape).ravel()
        held = new_held.ravel()
        keep = np.isfinite(cost)
        levels, cost, last, held = levels[keep], cost[keep], last[keep], held[keep]
    return cost.min()


@pytest.mark.parametrize("priced", [False, True])
def test_constrained_dp_matches_brute_force_on_a_tiny_case(priced):
    st = _limited(min_run_s=240, min_rest_s=240)  # hold 2 steps of 2 min
    model = PhysicsStepModel(st)
    opt = ConstrainedOptimum(model, level_step_m=0.001, power_levels=(0.6, 1.0), alarm_margin_m=0.0)
    assert opt.hold == 2 and opt.n_combos == 10
    inflow = np.array([9000.0, 4000.0, 12000.0, 6000.0, 3000.0])
    online = np.ones((inflow.size, st.n_pumps), dtype=bool)
    prices = np.array([0.1, 0.2, 0.2, 0.1, 0.05]) if priced else None
    weights = PerfectInformationOptimum.price_weights(prices, inflow.size)
    value = opt.backward_states(inflow, online, price_per_kwh=prices)
    free = PerfectInformationOptimum(model, level_step_m=0.001, power_levels=(0.6, 1.0), alarm_margin_m=0.0)
    loose = free.backward(inflow, online, price_per_kwh=prices)
    gaps = []
    for level0 in (6.0, 7.0, 4.0):
        exact = brute_force(opt, inflow, level0, weights)
        dp = float(np.interp(level0, opt.levels_m, value[0, 0, opt.hold - 1]))  # free at the start
        assert dp == pytest.approx(exact, rel=0.01, abs=0.2), f"from {level0} m"
        bound = float(np.interp(level0, free.levels_m, loose[0]))
        assert bound <= dp + 1e-6  # the unconstrained optimum is the looser bound
        gaps.append(dp - bound)
    assert max(gaps) > 0.05  # the limits cost something here (the test can fail)


def test_without_limits_it_is_the_unconstrained_dp():
    st = load_station("stations/default.yaml")
    model = PhysicsStepModel(st)
    rng = np.random.default_rng(4)
    q = generate_intake(st.virtual.intake, "2024-01-20", 40, st.step_s, rng)["inflow_m3h"].to_numpy()
    online = np.ones((q.size, st.n_pumps), dtype=bool)
    c = ConstrainedOptimum(model, power_levels=(0.4, 0.7, 1.0)).backward_states(q, online)
    u = PerfectInformationOptimum(model, power_levels=(0.4, 0.7, 1.0)).backward(q, online)
    assert c.shape[1:3] == (10, 1)
    np.testing.assert_allclose(c[:, 3, 0], u, rtol=1e-12)


def test_constrained_optimum_in_closed_loop_breaks_no_limit_and_costs_more():
    st = load_station("stations/default_motors.yaml")
    model = PhysicsStepModel(st)
    n = 360  # 12 h
    rng = np.random.default_rng(8)
    q = generate_intake(st.virtual.intake, "2024-02-01", n, st.step_s, rng)["inflow_m3h"].to_numpy()
    online = np.ones((n, st.n_pumps), dtype=bool)
    kw = {"level_step_m": 0.05, "power_levels": (0.4, 0.6, 0.8, 1.0)}
    cons = ConstrainedOptimumController(ConstrainedOptimum(model, **kw), q, online, cleanout=False)
    free = OptimumController(PerfectInformationOptimum(model, **kw), q, online, 6.0)
    cols = [st.pump_columns(i)[0] for i in range(st.n_pumps)]
    out = {}
    for name, ctl in (("constrained", cons), ("free", free)):
        traj = run_closed_loop(VirtualStation(st), ctl, q, online, 6.0)
        out[name] = (traj, violations(st, traj[cols].to_numpy() > 0, online))
    traj, v = out["constrained"]
    assert v == dict.fromkeys(v, 0), v
    assert (traj["level_m"] <= st.levels.alarm_m).all()
    assert sum(out["free"][1].values()) > 0  # the unconstrained optimum does break them
    assert traj["energy_kwh"].sum() >= out["free"][0]["energy_kwh"].sum() * 0.99
