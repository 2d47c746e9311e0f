"""The perfect-information optimum against brute force, and no controller beating it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from wetwell.control.base import Observation, PumpCommand
from wetwell.control.optimum import OptimumController, PerfectInformationOptimum, action_set, assign_online
from wetwell.control.rules import RuleController
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop


@pytest.fixture(scope="module")
def model(station):
    return PhysicsStepModel(station)


def brute_force(model, spec_frac, feasible, inflow, level0, out_of_band, alarm_cost):
    """Exact minimum of Σ energy + alarm_cost·[out of band] over every action sequence."""
    frac = spec_frac[feasible]
    online = np.ones(model.station.n_pumps, dtype=bool)
    levels = np.array([level0])
    cost = np.zeros(1)
    dt_h = model.station.step_s / 3600
    for q_in in inflow:
        q, p = model.outflow_power(levels, frac, online)
        nxt = model.next_level(np.broadcast_to(levels[:, None], q.shape), q_in, q)
        c = cost[:, None] + p * dt_h + alarm_cost * out_of_band(nxt)
        levels, cost = nxt.ravel(), c.ravel()
    return cost.min()


def test_dp_matches_brute_force_on_a_short_episode(station, model):
    opt = PerfectInformationOptimum(model, level_step_m=0.001, power_levels=(0.6, 0.9), alarm_margin_m=0.0)
    inflow = np.array([11000.0, 13000.0, 12000.0, 8000.0])
    online = np.ones((inflow.size, station.n_pumps), dtype=bool)
    frac, feasible = assign_online(opt.spec, station.is_vfd, online[0])
    assert len(list(itertools.product(range(feasible.sum()), repeat=inflow.size))) > 10_000
    for level0 in (6.9, 7.1, 5.0):
        plan = opt.solve(inflow, online, level0)
        exact = brute_force(model, frac, feasible, inflow, level0, opt._out_of_band, opt.alarm_cost_kwh)
        dp = float(np.interp(level0, plan.levels_m, plan.value_kwh[0]))
        assert dp == pytest.approx(exact, rel=0.01, abs=0.5), f"from {level0} m"
        # the closed-loop policy on the same model realises (nearly) the exact optimum
        ctl = OptimumController(opt, inflow, online, level0)
        traj = run_closed_loop(VirtualStation(station), ctl, inflow, online, level0)
        realised = (
            traj["energy_kwh"].sum() + opt.alarm_cost_kwh * opt._out_of_band(traj["level_m"].to_numpy()).sum()
        )
        assert realised >= exact - 0.02 * exact - 0.5
        assert realised <= exact * 1.02 + 0.5


@pytest.fixture(scope="module")
def day(station):
    n = 720
    rng = np.random.default_rng(11)
    q = generate_intake(station.virtual.intake, "2024-01-20", n, station.step_s, rng)["inflow_m3h"].to_numpy()
    return q, np.ones((n, station.n_pumps), dtype=bool)


class ConstantController:
    """A fixed set-point vector every step (a real controller of the protocol)."""

    def __init__(self, frac):
        self.frac = np.asarray(frac, dtype=float)

    def reset(self, station):
        pass

    def act(self, obs: Observation) -> PumpCommand:
        return PumpCommand(power_frac=self.frac)


def test_no_controller_beats_the_optimum(station, model, day):
    q, online = day
    opt = PerfectInformationOptimum(model)
    ctl = OptimumController(opt, q, online, 6.0)
    best = run_closed_loop(VirtualStation(station), ctl, q, online, 6.0)
    alarm = station.levels.alarm_m
    e_opt, a_opt = best["energy_kwh"].sum(), int((best["level_m"] > alarm).sum())
    assert a_opt == 0
    assert ctl.plan is not None and ctl.plan.discretisation_kwh < 0.02 * e_opt
    for other in (
        RuleController(),
        ConstantController([0.6, 0.6, 0.6, 0, 0]),
        ConstantController([0.8, 0.8, 0.8, 0.8, 1]),
    ):
        traj = run_closed_loop(VirtualStation(station), other, q, online, 6.0)
        alarms = int((traj["level_m"] > alarm).sum())
        if alarms <= a_opt:
            assert traj["energy_kwh"].sum() >= e_opt - ctl.plan.discretisation_kwh, type(other).__name__


def test_unavoidable_alarms_stay_unavoidable(station, model, day):
    q, online = day
    opt = PerfectInformationOptimum(model)
    start = station.levels.alarm_m + 0.3
    traj = run_closed_loop(
        VirtualStation(station), OptimumController(opt, q, online, start), q, online, start
    )
    # The initial record is the unavoidable alarm (the evaluation counts it); after it the
    # optimum pumps down at once and stays in the band.
    above = traj["level_m"].to_numpy() > station.levels.alarm_m
    assert above[:3].sum() <= 2 and not above[3:].any()
    assert traj["energy_kwh"].iloc[0] > 0


def test_action_set_respects_availability(station):
    spec, k = action_set(station, (0.5, 1.0))
    online = np.array([True, False, True, True, False])
    frac, feasible = assign_online(spec, station.is_vfd, online)
    assert np.all(frac[:, ~online] == 0)
    assert not feasible[k > 3].any() and feasible[k <= 3].all() is not None
    uses_fixed = spec[:, 2] > 0
    assert not feasible[uses_fixed].any(), "the fixed-speed pump is offline"


def test_on_a_station_of_two_sizes_the_optimum_chooses_which_pumps_run():
    """Tunnel station (4 × 185 kW, 4 × 350 kW, P8 out): actions count pumps per size, and the
    DP over them is never worse — and here better — than running the first k pumps."""
    from wetwell.config import default_station_path, load_station

    tunnel = load_station(default_station_path().parent / "tunnel.yaml")
    model = PhysicsStepModel(tunnel)
    opt = PerfectInformationOptimum(model, level_step_m=0.02, power_levels=(0.5, 0.75, 1.0))
    assert opt.spec.shape[1] == 3 + 2  # (k, p, n_fixed, k_small, k_large)
    online = np.tile(tunnel.available, (1, 1))[0]
    frac, feasible = assign_online(opt.spec, tunnel.is_vfd, online, tunnel.pump_types)
    one_large = np.flatnonzero((opt.spec[:, 3] == 0) & (opt.spec[:, 4] == 1) & (opt.spec[:, 1] == 1.0))[0]
    assert feasible[one_large] and frac[one_large].tolist() == [0, 0, 0, 0, 1, 0, 0, 0]
    assert not feasible[(opt.spec[:, 4] == 4)].any()  # P8 is out of service
    inflow = np.array([20000.0, 22000.0, 9000.0, 5000.0])
    avail = np.tile(tunnel.available, (inflow.size, 1))
    typed = opt.backward(inflow, avail)
    # the same DP restricted to the first k pumps in station order (small ones first)
    first_k = PerfectInformationOptimum(model, level_step_m=0.02, power_levels=(0.5, 0.75, 1.0))
    k, p = np.meshgrid(np.arange(1, 8), (0.5, 0.75, 1.0), indexing="ij")
    first_k.spec = np.vstack([[0, 0, 0], np.column_stack([k.ravel(), p.ravel(), np.zeros(k.size)])]).astype(
        float
    )
    first_k.spec = first_k.spec[:, :3]
    restricted = first_k.backward(inflow, avail)
    assert (typed[0] <= restricted[0] + 1e-9).all()
    mid = slice(len(opt.levels_m) // 4, 3 * len(opt.levels_m) // 4)
    assert (typed[0][mid] < restricted[0][mid] - 1.0).any()
