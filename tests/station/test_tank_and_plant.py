"""Tank geometry, mass balance and the plant's conservation of water."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.config import load_station
from wetwell.control.base import PumpCommand
from wetwell.control.rules import RuleController
from wetwell.station.drives import DriveSet, speed_from_power
from wetwell.station.hydraulics import PumpSet, electrical_power_kw, operating_point
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop
from wetwell.station.tank import TankGeometry


def test_table_tank_roundtrip(station, tmp_path):
    import yaml

    data = yaml.safe_load(open("stations/default.yaml"))
    data = {k: v for k, v in data.items() if not k.startswith("_")}
    data["tank"] = {"level_m": [0, 2, 5, 9], "volume_m3": [0, 600, 2400, 5600]}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    st = load_station(path)
    tank = TankGeometry.from_station(st)
    levels = np.linspace(0.1, 8.9, 50)
    np.testing.assert_allclose(tank.level(tank.volume(levels)), levels, rtol=1e-12)
    assert float(tank.volume(3.5)) == pytest.approx(600 + 1.5 * 600)  # area 600 m² between 2 and 5 m
    assert float(tank.area_m2(6.0)) == pytest.approx(800)


def test_mass_balance_closes_to_round_off(station):
    """Over a stormy stretch: ΔV = Σ (Q_in − Q_out) dt − bypass − spill, to round-off."""
    rng = np.random.default_rng(1)
    n = 2000
    intake = generate_intake(station.virtual.intake, "2024-01-10", n, station.step_s, rng)[
        "inflow_m3h"
    ].to_numpy()
    intake = intake * 1.6  # push it into alarm and bypass territory
    plant = VirtualStation(station)
    online = np.ones((n, station.n_pumps), dtype=bool)
    traj = run_closed_loop(plant, RuleController(), intake, online, 6.0)
    tank = TankGeometry.from_station(station)
    dt_h = station.step_s / 3600
    v0 = float(tank.volume(6.0))
    v_end = float(tank.volume(traj["level_m"].iloc[-1]))
    balance = (
        v0
        + (intake.sum() - traj["outflow_m3h"].sum()) * dt_h
        - traj["bypass_m3"].sum()
        - traj["overflow_m3"].sum()
    )
    assert traj["bypass_m3"].sum() > 0, "the test should reach the bypass"
    assert v_end == pytest.approx(balance, rel=1e-9, abs=1e-6)


def test_power_setpoint_is_met_by_the_drive(station):
    pumps, drives = PumpSet.from_station(station), DriveSet.from_station(station)
    online = np.ones(5, dtype=bool)
    frac = np.array([0.7, 0.5, 0.0, 0.05, 1.0])
    head = 5.0
    s = speed_from_power(frac, online, head, drives, pumps)
    assert s[2] == 0.0 and s[3] == 0.0, "below power_stop_frac the pump stops"
    assert s[4] == 1.0, "the fixed-speed pump runs at rated speed"
    from wetwell.station.hydraulics import pump_flow_m3s

    for i in (0, 1):
        q = pump_flow_m3s(head, s[i], pumps.shutoff_head_m[i], pumps.k_s2_m5[i])
        p = electrical_power_kw(np.full(5, q), head, np.full(5, s[i]), pumps)[i]
        assert p == pytest.approx(frac[i] * pumps.rated_power_kw[i], rel=1e-4)


def test_plant_power_command_reaches_setpoint_at_operating_point(station):
    plant = VirtualStation(station)
    online = np.ones(5, dtype=bool)
    plant.reset(6.0, online)
    step = plant.step(PumpCommand(power_frac=np.array([0.7, 0.7, 0, 0, 0])), 6000.0, online)
    np.testing.assert_allclose(step.power_kw[:2], 0.7 * 110, rtol=0.02)
    head, _ = operating_point(plant.speed_ratio, plant.level_m, plant.pumps)
    assert step.outflow_m3h > 0 and head > 0


def test_offline_pump_never_runs(station):
    plant = VirtualStation(station)
    online = np.array([False, True, True, True, True])
    plant.reset(6.0, online)
    st = plant.step(PumpCommand(freq_hz=np.full(5, 50.0)), 8000.0, online)
    assert st.power_kw[0] == 0.0 and np.all(st.power_kw[1:] > 0)


def test_wear_raises_energy(station):
    online = np.ones(5, dtype=bool)
    cmd = PumpCommand(freq_hz=np.array([45.0, 45.0, 0, 0, 0]))
    new, worn = VirtualStation(station), VirtualStation(station, wear_frac=0.1)
    for p in (new, worn):
        p.reset(6.0, online)
    e_new = new.step(cmd, 6000.0, online).energy_kwh
    e_worn = worn.step(cmd, 6000.0, online).energy_kwh
    assert e_worn == pytest.approx(e_new / 0.9, rel=1e-9)
