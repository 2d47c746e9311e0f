"""MPC plans the clean-out itself on a station with one (``default_motors``: motor limits, so the
constrained planner), checked from the plant's own level log over a January night."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from tests.control.cleanout_helpers import START, Recorder, episode_result, intake, station
from wetwell.alarm import cleaned
from wetwell.config import Station
from wetwell.control.limits import violations
from wetwell.control.mpc import ModelPredictiveController, supervised_margin_m
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits, SafetySupervisor
from wetwell.evaluate.kpis import EpisodeResult, money_figures
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop

DAYS = 0.45  # 00:00-10:48 UTC (= Lisbon in January): the 02:00-06:00 window whole inside
H = 20  # the plan's leads [steps]


def _run(st: Station, controller) -> tuple[pd.DataFrame, EpisodeResult]:
    q = intake(st, DAYS + H * st.step_s / 86400, seed=3)
    n = int(round(DAYS * 86400 / st.step_s))
    k = np.arange(n)[:, None] + 1 + np.arange(H)[None, :]
    perfect = q[np.minimum(k, q.size - 1)]  # (N, H): the intake of the next H steps
    traj = run_closed_loop(
        VirtualStation(st),
        controller,
        q[:n],
        np.ones((n, st.n_pumps), dtype=bool),
        st.levels.setpoint_m,
        forecast_fn=lambda i: perfect[i][None, :],
        start_utc=START,
    )
    return traj, episode_result(st, traj)


def _mpc(st: Station, cleanout: bool = True) -> ModelPredictiveController:
    return ModelPredictiveController(
        PhysicsStepModel(st),
        alarm_margin_m=supervised_margin_m(st, SafetyLimits()),
        limits_station=st,
        cleanout=cleanout,
    )


@pytest.fixture(scope="module")
def motors() -> Station:
    return station("default_motors.yaml")


def test_mpc_plans_the_clean_out_and_is_left_in_charge(motors: Station) -> None:
    mpc = _mpc(motors)
    assert mpc.does_cleanout
    rec = Recorder(SafetySupervisor(mpc, RuleController(), SafetyLimits()))
    traj, res = _run(motors, rec)
    figures = money_figures(motors, [res])
    assert figures["cleanouts_missed"] == 0 and figures["limit_violations"] == 0
    assert not any(r.startswith("cleanout:") for d in rec.decisions for r in d.reasons), "not taken over"
    level = traj["level_m"].to_numpy()
    c = motors.cleanout
    assert c is not None
    # due at 04:00 (4 h after the start, inside the window): reached within the deadline, the
    # horizon seen then (H + 1 steps), plus a step of slack for the plan's grid
    first = int(np.flatnonzero(cleaned(level, c))[0])  # level[k] ends step k
    due = int(4 * 3600 / motors.step_s)
    assert due <= first <= due + H + 1
    assert level.min() >= motors.levels.band_low_m
    running = res.power_kw > 0
    assert sum(violations(motors, running, np.ones_like(running)).values()) == 0


def test_mpc_without_its_clean_out_misses_it_alone_and_the_supervisor_runs_it(motors: Station) -> None:
    alone = _mpc(motors, cleanout=False)
    assert not alone.does_cleanout
    _, res = _run(motors, alone)
    assert money_figures(motors, [res])["cleanouts_missed"] == 1  # the test above can fail
    rec = Recorder(SafetySupervisor(_mpc(motors, cleanout=False), RuleController(), SafetyLimits()))
    _, res = _run(motors, rec)
    assert money_figures(motors, [res])["cleanouts_missed"] == 0
    assert any(r.startswith("cleanout:") for d in rec.decisions for r in d.reasons)


def test_without_motor_limits_mpc_plans_the_clean_out_on_a_hold_of_one_step(motors: Station) -> None:
    free = station("default.yaml").model_copy(update={"cleanout": motors.cleanout, "tariff": motors.tariff})
    mpc = _mpc(free)
    assert mpc.hold == 1 and mpc.constrained and mpc.does_cleanout
    # told to leave the clean-out, it keeps the unconstrained plan and the supervisor runs it
    alone = _mpc(free, cleanout=False)
    assert not alone.constrained and not alone.does_cleanout
