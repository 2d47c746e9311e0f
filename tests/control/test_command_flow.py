"""``CommandFlow.command_level_m`` — the level a command leaves after one step, which the high
guard's ``guard_look_ahead: command`` acts on — against the virtual station's own step (its
physics substeps, the drive's power loop at each substep's head) from the same state.

On a rising step the reckoning must not be below the physics (the guard would act late): the
outflow it takes at the starting level is the least the pumps give on the way up. Stations: the
default (2-min step), ``default_motors`` and the tunnel (two pump sizes, one out of service,
15-min step).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wetwell.config import load_station
from wetwell.control.base import PumpCommand
from wetwell.control.outflow import CommandFlow
from wetwell.station.plant import VirtualStation

STATIONS = Path(__file__).resolve().parents[2] / "stations"


@pytest.mark.parametrize("name", ["default", "default_motors", "tunnel"])
def test_the_reckoned_level_is_not_below_the_physics_on_a_rising_step(name: str) -> None:
    station = load_station(STATIONS / f"{name}.yaml")
    flow, plant = CommandFlow(station), VirtualStation(station)
    lv = station.levels
    online = np.array([p.available for p in station.pumps], dtype=bool)
    rng = np.random.default_rng(7)
    gaps = []
    for _ in range(200):
        level = float(rng.uniform(lv.band_low_m, lv.alarm_m - 0.05))
        frac = np.where(rng.random(station.n_pumps) < 0.5, rng.random(station.n_pumps), 0.0)
        # up to what lifts the tank a metre in one step with every pump stopped
        area_m2 = float(flow.tank.volume(level + 1.0) - flow.tank.volume(level))
        intake = float(rng.uniform(0.0, area_m2 * 3600.0 / station.step_s))
        reckoned = flow.command_level_m(frac, True, online, level, intake)
        plant.reset(level, online)
        actual = plant.step(PumpCommand(power_frac=frac), intake, online).level_m
        if actual > level:
            gaps.append(reckoned - actual)
    gap = np.array(gaps)
    assert gap.size > 50  # rising steps were drawn
    assert gap.min() > -1e-6, gap.min()  # never below the physics
    assert np.median(gap) < 0.01  # and mostly on it (the tunnel's 15-min steps err up to ~0.2 m high)
