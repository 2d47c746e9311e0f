"""A station without ``cleanout:`` (or MPC told to leave it, ``cleanout=False``) gets the very
MPC decisions it got before MPC chose when to clean out: checked against a reference written by
this module's ``_decisions`` at commit 853592f (before the change)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tests.control.cleanout_helpers import station
from tests.control.mpc_cleanout_cases import CommandLog
from wetwell.config import Station
from wetwell.control.mpc import ModelPredictiveController, supervised_margin_m
from wetwell.control.safety import SafetyLimits
from wetwell.station.intake import generate_intake
from wetwell.station.plant import PhysicsStepModel, VirtualStation
from wetwell.station.simulate import run_closed_loop
from wetwell.tariff import PriceBook, price_rows

REFERENCE = Path(__file__).parent / "data" / "mpc_no_cleanout.json"
START = pd.Timestamp("2024-01-15 06:00", tz="UTC")  # a Monday: the day rate starts at 07:00 Lisbon
STEPS = 90
H = 20


def _case(name: str) -> tuple[Station, bool]:
    motors = station("default_motors.yaml")
    if name == "default_motors, no cleanout":
        return motors.model_copy(update={"cleanout": None}), True
    if name == "default_motors, cleanout=False":
        return motors, False
    assert name == "default, the motors' tariff"
    return station("default.yaml").model_copy(update={"tariff": motors.tariff}), True


def _decisions(name: str) -> list[list[float]]:
    st, cleanout = _case(name)
    q = generate_intake(
        st.virtual.intake, START.tz_localize(None), STEPS + H + 1, st.step_s, np.random.default_rng(4)
    )["inflow_m3h"].to_numpy()
    k = np.arange(STEPS)[:, None] + 1 + np.arange(H)[None, :]
    rows = np.stack([0.9 * q[k], q[k], 1.1 * q[k]], axis=1)  # (N, 3, H)
    times = pd.date_range(START, periods=STEPS, freq=pd.Timedelta(seconds=st.step_s))
    assert st.tariff is not None
    prices = price_rows(PriceBook.of(st.tariff), times, st.step_s, H)
    mpc = ModelPredictiveController(
        PhysicsStepModel(st),
        uncertainty="upper",
        alarm_margin_m=supervised_margin_m(st, SafetyLimits()),
        limits_station=st,
        start_cost_kwh=2.0,
        cleanout=cleanout,
    )
    log = CommandLog(mpc)
    run_closed_loop(
        VirtualStation(st),
        log,
        q[:STEPS],
        np.ones((STEPS, st.n_pumps), dtype=bool),
        st.levels.setpoint_m,
        forecast_fn=lambda i: rows[i],
        start_utc=START,
        price_fn=lambda i: prices[i],
    )
    return log.commands


CASES = ["default_motors, no cleanout", "default_motors, cleanout=False", "default, the motors' tariff"]


@pytest.mark.parametrize("name", CASES)
def test_mpc_without_a_clean_out_is_unchanged(name: str) -> None:
    ref = json.loads(REFERENCE.read_text())[name]
    now = _decisions(name)
    assert len({tuple(c) for c in ref}) > 3  # the reference moves: the comparison can fail
    np.testing.assert_allclose(np.array(now), np.array(ref), rtol=0, atol=1e-12)


if __name__ == "__main__":  # write the reference (only before a change that must keep it)
    REFERENCE.write_text(json.dumps({name: _decisions(name) for name in CASES}))
