"""The emulator behind the Plant interface: rule control tracks its record; open-loop drift vs physics."""

from __future__ import annotations

import dataclasses

import numpy as np

from wetwell.control.base import PumpCommand
from wetwell.control.rules import RuleController
from wetwell.emulator.checks import open_loop_drift
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.plant import EmulatorPlant
from wetwell.plant import Plant
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import run_closed_loop


def test_rule_control_on_the_emulator_tracks_its_record(fitted):
    rv = fitted.fit.scores["rules_vs_record"]
    rec, emu = rv["record"], rv["emulator"]
    assert rec["steps"] == emu["steps"] > 1000
    assert abs(rv["energy_gap_frac"]) < 0.08
    assert abs(rv["level_mean_gap_m"]) < 0.15
    assert abs(emu["level_std_m"] - rec["level_std_m"]) < 0.5 * rec["level_std_m"]


def test_same_closed_loop_call_on_emulator_and_physics(fitted):
    """One run_closed_loop call, two plants: energy and level agree closely over a day."""
    emu = fitted.fit.emulator
    plant = EmulatorPlant(emu)
    assert isinstance(plant, Plant)
    bank = load_bank(fitted.data_dir, fitted.station, "none").select("test")
    s, n = int(bank.start[0]), 720
    q, on = bank.inflow_m3h[s : s + n], bank.online[s : s + n]
    a = run_closed_loop(plant, RuleController(), q, on, 6.0)
    b = run_closed_loop(VirtualStation(fitted.station), RuleController(), q, on, 6.0)
    assert a["energy_kwh"].sum() == np.float64(a["energy_kwh"].sum()) > 0
    assert abs(a["energy_kwh"].sum() / b["energy_kwh"].sum() - 1) < 0.08
    assert abs(a["level_m"].mean() - b["level_m"].mean()) < 0.15
    # Frequencies reported back are those commanded (within the drive limits).
    cmd = a[[f"pump{i + 1}_command" for i in range(5)]].to_numpy()
    freq = a[[f"pump{i + 1}_freq_hz" for i in range(5)]].to_numpy()
    np.testing.assert_allclose(freq[cmd > 0], np.clip(cmd[cmd > 0], 35, 50))


def test_power_set_point_command_moves_the_level_the_right_way(fitted):
    plant = EmulatorPlant(fitted.fit.emulator)
    on = np.ones(5, dtype=bool)
    plant.reset(6.0, on)
    up = plant.step(PumpCommand(power_frac=np.zeros(5)), 10000.0, on)
    assert up.level_m > 6.0 and up.energy_kwh == 0.0 and up.outflow_m3h == 0.0
    plant.reset(6.0, on)
    down = plant.step(PumpCommand(power_frac=np.array([1.0, 1.0, 1.0, 1.0, 1.0])), 10000.0, on)
    assert down.level_m < 6.0 and down.outflow_m3h > 10000.0
    # The reported frequency is the speed that draws the power: maximum at a 100 % set-point.
    np.testing.assert_allclose(down.freq_hz, 50.0, atol=0.01)


def test_open_loop_drift_is_finite_and_reasonable(fitted):
    drift = fitted.fit.scores["open_loop_drift"]
    assert drift["windows"] >= 4
    for h in (20, 100, 200):
        v = drift[f"level_rms_m_at_{h}"]
        assert np.isfinite(v) and 0.0 < v < 0.6, (h, v)
    # The drift is measured, not assumed: a plant that never moves the level drifts further.
    bank = load_bank(fitted.data_dir, fitted.station, "none").select("test")
    frozen = fitted.fit.emulator
    worse = open_loop_drift(
        dataclasses.replace(frozen, level=type(frozen.level)(coef=np.array([0.0, 1.0, 0.0, 0.0, 0.0]))),
        bank,
        max_windows=4,
    )
    assert worse["level_rms_m_at_200"] > drift["level_rms_m_at_200"]
