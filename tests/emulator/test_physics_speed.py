"""The faster physics (issue 15) against the values the emulator gave before it.

``data/physics_reference.npz`` holds the drives' 33-point speed table, the operating point's
Newton and the physics power/outflow of the implementation before the speed work, on random
inputs of the default and tunnel stations (``data/make_physics_reference.py``). The speed is
now the exact inverse of the power curve (tests/station/test_hydraulics.py); the old table was
exact to within one of its cells, so the two agree to one cell in speed, and the flows and
powers that follow agree to 1e-4 of the rated powers and 5e-4 of the station's flow on 95 % of the rows
and within 1 % on all (a pump near its shut-off head, where flow is most sensitive to speed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wetwell.config import default_station_path, load_station
from wetwell.emulator.identify import physics_outflow_m3h
from wetwell.emulator.power import PhysicsPowerModel
from wetwell.station.drives import DriveSet, speed_from_power
from wetwell.station.hydraulics import PumpSet, operating_point

REF = np.load(Path(__file__).parent / "data" / "physics_reference.npz")


@pytest.fixture(params=["default", "tunnel"])
def case(request):
    name = request.param
    station = load_station(default_station_path().parent / f"{name}.yaml")
    ref = {k.removeprefix(f"{name}_"): REF[k] for k in REF.files if k.startswith(f"{name}_")}
    return station, PumpSet.from_station(station), DriveSet.from_station(station), ref


def test_operating_point_equals_the_reference(case):
    _, pumps, _, ref = case
    head, flows = operating_point(ref["speed"], ref["level_m"], pumps)
    np.testing.assert_allclose(head, ref["op_head_m"], atol=1e-7)
    np.testing.assert_allclose(flows, ref["op_flows_m3s"], atol=1e-7)


def test_speed_from_power_within_one_cell_of_the_old_table(case):
    _, pumps, drives, ref = case
    static = pumps.discharge_elevation_m - ref["level_m"]
    s = speed_from_power(ref["frac"], ref["online"], static, drives, pumps)
    cell = (drives.max_speed_ratio - drives.min_speed_ratio) / 32
    assert np.all(np.abs(s - ref["speed_at_static"]) <= cell + 1e-12)
    assert np.array_equal(s > 0, ref["speed_at_static"] > 0)  # the same pumps run
    assert np.median(np.abs(s - ref["speed_at_static"])) < 1e-6


def test_power_and_outflow_equal_the_reference(case):
    station, pumps, drives, ref = case
    model = PhysicsPowerModel.build(station, drives.min_speed_ratio)
    power = model.from_setpoint(ref["frac"], ref["online"], ref["level_m"])
    rated = pumps.rated_power_kw
    dp = np.abs(power - ref["setpoint_power_kw"]) / rated
    assert dp.max() < 0.01 and np.quantile(dp, 0.95) < 1e-4
    q_full = float(ref["physics_outflow_m3h"].max())
    q, _ = physics_outflow_m3h(pumps, drives, ref["setpoint_power_kw"], ref["level_m"])
    dq = np.abs(q - ref["physics_outflow_m3h"]) / q_full
    assert dq.max() < 0.01 and np.quantile(dq, 0.95) < 5e-4
    # One station at a time (the plants' scalar path) gives the batch's answer.
    for r in range(0, len(power), 37):
        one = model.from_setpoint(ref["frac"][r : r + 1], ref["online"][r : r + 1], ref["level_m"][r : r + 1])
        np.testing.assert_allclose(one[0], power[r], rtol=1e-6, atol=1e-6)
