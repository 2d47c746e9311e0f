"""MPC under motor limits: it never plans a violation, and without limits it is the plain DP."""

from __future__ import annotations

import numpy as np

from wetwell.config import load_station
from wetwell.control.base import Observation
from wetwell.control.constrained import ConstrainedOptimum
from wetwell.control.limits import LIMITS, running_of, violations
from wetwell.control.mpc import ModelPredictiveController
from wetwell.control.optimum import assign_online
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop


def commands(traj, station) -> np.ndarray:
    return traj[[f"pump{i + 1}_command" for i in range(station.n_pumps)]].to_numpy()


def day_intake(station, n: int, start: str = "2024-02-12", seed: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = generate_intake(station.virtual.intake, start, n + 21, station.step_s, rng)["inflow_m3h"]
    return q.to_numpy()


def test_without_limits_the_constrained_route_makes_the_same_moves(station):
    """On a station without limits MPC keeps the unconstrained DP; forced through the constrained
    DP with a hold of one step it takes the very same moves (replanning, scenarios, a start price,
    a pump going offline)."""
    model = PhysicsStepModel(station)
    n = 60
    q = day_intake(station, n)
    online = np.ones((n, station.n_pumps), dtype=bool)
    online[25:40, 1] = False

    def fc(k: int) -> np.ndarray:
        lead = q[k + 1 : k + 21]
        return np.vstack([0.9 * lead, lead, 1.1 * lead])

    kw = {"replan_every_steps": 2, "start_cost_kwh": 3.0, "uncertainty": "median"}
    plain = ModelPredictiveController(model, **kw)  # type: ignore[arg-type]
    assert plain.hold == 1 and not plain.constrained and not isinstance(plain.dp, ConstrainedOptimum)
    forced = ModelPredictiveController(model, constrained=True, **kw)  # type: ignore[arg-type]
    assert isinstance(forced.dp, ConstrainedOptimum)
    a = run_closed_loop(VirtualStation(station), plain, q[:n], online, 6.0, fc)
    b = run_closed_loop(VirtualStation(station), forced, q[:n], online, 6.0, fc)
    np.testing.assert_array_equal(commands(a, station), commands(b, station))
    assert a["starts"].sum() > 0  # the moves compared are not all "off"


def obs_of(station, running, online=None) -> Observation:
    n = station.n_pumps
    return Observation(
        step=0,
        level_m=6.0,
        inflow_m3h=5000.0,
        online=np.ones(n, dtype=bool) if online is None else np.asarray(online, dtype=bool),
        power_kw=np.where(np.asarray(running, dtype=bool), 50.0, 0.0),
        freq_hz=np.zeros(n),
    )


def test_pump_state_is_read_from_the_running_pumps_and_counted():
    st = load_station("stations/default_motors.yaml")
    mpc = ModelPredictiveController(PhysicsStepModel(st))
    assert mpc.hold == 5 and isinstance(mpc.dp, ConstrainedOptimum)
    dp = mpc.dp
    two = [True, True, False, False, False]
    other_two = [False, True, False, True, False]  # other pumps, the same combination
    three = [True, True, False, False, True]  # two VFD pumps and the fixed-speed one
    mpc.reset(st)
    c2, j = mpc.pump_state(obs_of(st, two))
    assert j == mpc.hold - 1  # nothing known at the start: free to change
    assert c2 == dp.combination_of(other_two) != dp.combination_of(three)
    c3, j = mpc.pump_state(obs_of(st, three))
    assert (c3, j) == (dp.combination_of(three), 0)  # just changed: held one step
    for held in range(2, 7):
        assert mpc.pump_state(obs_of(st, three)) == (c3, min(held, mpc.hold) - 1)
    mpc.pump_state(obs_of(st, two))
    offline = np.array([True, True, True, False, True])
    assert mpc.pump_state(obs_of(st, two, offline))[1] == mpc.hold - 1  # a pump went offline: free
    # every combination the actions make is found again from its running pumps
    frac, _ = assign_online(dp.spec, st.is_vfd, np.ones(st.n_pumps, dtype=bool), st.pump_types)
    found = [dp.combination_of(running_of(f, True, st.is_vfd, st.control.power_stop_frac)) for f in frac]
    np.testing.assert_array_equal(found, dp.combo)


def test_closed_loop_on_default_motors_breaks_no_limit():
    """Three hours of the physics of ``default_motors`` (6 starts/h, 10 min run and rest), no
    supervisor: the motor limiter replayed on MPC's command log counts no violation of any
    limit, while the same MPC planning without the limits breaks them."""
    st = load_station("stations/default_motors.yaml")
    model = PhysicsStepModel(st)
    n = 90
    q = day_intake(st, n)
    online = np.ones((n, st.n_pumps), dtype=bool)

    def fc(k: int) -> np.ndarray:
        return q[None, k + 1 : k + 21]

    out = {}
    for name, hold in (("limited", None), ("free", 1)):
        mpc = ModelPredictiveController(model, hold=hold, replan_every_steps=2)
        traj = run_closed_loop(VirtualStation(st), mpc, q[:n], online, 6.0, fc)
        run = running_of(commands(traj, st), True, st.is_vfd, st.control.power_stop_frac)
        out[name] = (traj, violations(st, run, online))
    traj, broken = out["limited"]
    assert broken == dict.fromkeys(LIMITS, 0), broken
    assert traj["starts"].sum() > 0 and (traj["level_m"] > st.levels.alarm_m).sum() == 0
    # the plant's own record (pumps drawing power) agrees with the command log
    drawn = traj[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy() > 0
    assert violations(st, drawn, online) == dict.fromkeys(LIMITS, 0)
    free_traj, free_broken = out["free"]
    assert sum(free_broken.values()) > 0, free_broken  # so the test can fail
    assert free_traj["energy_kwh"].sum() < traj["energy_kwh"].sum()  # the limits cost energy
