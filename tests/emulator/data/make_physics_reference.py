"""Write ``physics_reference.npz``: the drives' and hydraulics' answers on random inputs, for regression tests.

Generated once with the implementation before the speed work of issue 15 (the drives' 33-point
speed table and the operating point's safeguarded Newton, commit 645a247), so that
``tests/emulator/test_physics_speed.py`` can check the faster solvers against the values the
emulator gave before. Inputs: the default station and the tunnel station (8 pumps, two sizes),
their true physics, 300 random rows each (level, power set-points, availability, speeds).

    PYTHONPATH=src python tests/emulator/data/make_physics_reference.py
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wetwell.config import default_station_path, load_station
from wetwell.emulator.identify import physics_outflow_m3h
from wetwell.emulator.power import PhysicsPowerModel
from wetwell.station.drives import DriveSet, speed_from_power
from wetwell.station.hydraulics import PumpSet, operating_point

N_ROWS = 300


def rows(name: str, rng: np.random.Generator) -> dict[str, np.ndarray]:
    station = load_station(default_station_path().parent / f"{name}.yaml")
    pumps, drives = PumpSet.from_station(station), DriveSet.from_station(station)
    n_p, lv = station.n_pumps, station.levels
    level = rng.uniform(lv.bottom_m + 0.05, lv.overflow_m, N_ROWS)
    frac = rng.uniform(0.0, 1.0, (N_ROWS, n_p)) * (rng.random((N_ROWS, n_p)) > 0.2)
    online = rng.random((N_ROWS, n_p)) > 0.1
    speed = np.where(
        rng.random((N_ROWS, n_p)) > 0.3,
        rng.uniform(drives.min_speed_ratio, drives.max_speed_ratio, (N_ROWS, n_p)),
        0.0,
    )
    static = pumps.discharge_elevation_m - level
    head, flows = operating_point(speed, level, pumps)
    model = PhysicsPowerModel.build(station, drives.min_speed_ratio)
    power = model.from_setpoint(frac, online, level)
    q_phys, s_phys = physics_outflow_m3h(pumps, drives, power, level)
    return {
        f"{name}_level_m": level,
        f"{name}_frac": frac,
        f"{name}_online": online,
        f"{name}_speed": speed,
        f"{name}_op_head_m": np.asarray(head),
        f"{name}_op_flows_m3s": flows,
        f"{name}_speed_at_static": speed_from_power(frac, online, static, drives, pumps),
        f"{name}_setpoint_power_kw": power,
        f"{name}_physics_outflow_m3h": q_phys,
        f"{name}_physics_speed": s_phys,
    }


def main() -> None:
    rng = np.random.default_rng(15)
    out: dict[str, np.ndarray] = {}
    for name in ("default", "tunnel"):
        out.update(rows(name, rng))
    path = Path(__file__).with_name("physics_reference.npz")
    np.savez_compressed(path, **out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
