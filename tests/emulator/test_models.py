"""The learned models on held-out virtual-station data: scores, monotonicity, physics references."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wetwell.emulator.model import load_emulator
from wetwell.emulator.outflow import outflow_features
from wetwell.emulator.trees import predict_trees
from wetwell.errors import ModelError
from wetwell.station.hydraulics import PumpSet, electrical_power_kw, operating_point


def test_out_of_sample_scores_meet_the_paper(fitted):
    s = fitted.fit.scores
    assert s["outflow_rows_test"] > 500 and s["level_transitions_test"] > 1000
    assert s["outflow_nmae"] <= 0.03  # paper 2.43 %
    assert s["level_mae_cm"] <= 5.0  # paper 4.32 cm
    assert s["outflow_mae_m3h"] <= s["outflow_rmse_m3h"]
    on_disk = json.loads((fitted.model_dir / "emulator.json").read_text())
    assert on_disk["outflow_nmae"] == pytest.approx(s["outflow_nmae"])
    assert (fitted.model_dir / "outflow_vs_power.png").stat().st_size > 10_000


def test_outflow_is_monotone_on_a_dense_grid(fitted_gbt):
    """Pure GBT: checked with LightGBM's own predict, independently of the fit's numpy check."""
    fitted = fitted_gbt
    emu, st = fitted.fit.emulator, fitted.station
    assert fitted.fit.scores["monotonicity_violations"]["power"] == 0
    assert fitted.fit.scores["monotonicity_violations"]["level"] == 0
    rated = emu.rated_kw
    sweep = np.linspace(0, 1, 61)
    levels = np.linspace(st.levels.bottom_m, st.levels.overflow_m, 41)
    rng = np.random.default_rng(0)
    for _ in range(6):
        background = rng.uniform(0, 1, st.n_pumps) * rated * (rng.random(st.n_pumps) < 0.6)
        for i in range(st.n_pumps):
            p = np.tile(background, (sweep.size * levels.size, 1))
            p[:, i] = np.repeat(sweep * rated[i], levels.size)
            h = np.tile(levels, sweep.size)
            q = emu.booster.predict(outflow_features(p, h, rated)).reshape(sweep.size, levels.size)
            assert np.all(np.diff(q, axis=0) >= -1e-9), f"outflow falls with pump {i + 1} power"
            assert np.all(np.diff(q, axis=1) >= -1e-9), "outflow falls with level"


def test_numpy_trees_equal_booster_on_station_inputs(fitted_gbt):
    fitted = fitted_gbt
    emu = fitted.fit.emulator
    rng = np.random.default_rng(2)
    p = (
        rng.uniform(0, 1, (3000, emu.station.n_pumps))
        * emu.rated_kw
        * (rng.random((3000, emu.station.n_pumps)) < 0.6)
    )
    h = rng.uniform(2, 8, 3000)
    x = outflow_features(p, h, emu.rated_kw)
    np.testing.assert_allclose(predict_trees(emu.trees, x), emu.booster.predict(x), rtol=1e-12, atol=1e-7)


@pytest.mark.parametrize("kind", ["physics+gbt", "gbt"])
def test_power_model_against_the_station_physics(kind, fitted, fitted_gbt):
    """Frequency→power vs the virtual station's wire-to-water power at the same operating point.

    Operating points as the rule control stages pumps (from three on, all but the last two hold
    50 Hz, DIGEST §2) — the region the record covers; one pump alone is rare in the record at
    this station's intake, so it is held to a looser bound.
    """
    fitted = fitted if kind == "physics+gbt" else fitted_gbt
    st, model = fitted.station, fitted.fit.emulator.power
    pumps = PumpSet.from_station(st)
    rel = []
    for n_run, level in ((1, 5.8), (2, 6.0), (3, 6.3), (4, 6.6)):
        for f in (38.0, 42.0, 46.0, 50.0):
            speed = np.zeros(st.n_pumps)
            speed[:n_run] = 1.0
            speed[max(n_run - 2, 0) : n_run] = f / 50.0
            head, flows = operating_point(speed, level, pumps, st.rising_main.discharge_elevation_m - level)
            truth = electrical_power_kw(flows, head, speed, pumps)[:n_run]
            freq = speed * 50.0
            pred = model.from_frequency(freq[None], np.ones((1, st.n_pumps), bool), np.array([level]))[
                0, :n_run
            ]
            err = np.abs(pred / truth - 1.0)
            assert err.max() < (0.10 if n_run == 1 else 0.06), (
                f"{n_run} pumps at {f} Hz, {level} m: {pred} vs {truth}"
            )
            rel.extend(err)
    assert np.mean(rel) < 0.025
    # Affinity: power rises steeply with speed (P ∝ s³ at similar points: 50/40 Hz → ×1.95).
    on = np.ones((1, st.n_pumps), bool)
    hi = model.from_frequency(np.array([[50.0, 50.0, 0, 0, 0]]), on, np.array([6.0]))[0, 0]
    lo = model.from_frequency(np.array([[40.0, 40.0, 0, 0, 0]]), on, np.array([6.0]))[0, 0]
    assert 1.5 < hi / lo < 2.5


@pytest.mark.parametrize("kind", ["physics+gbt", "gbt"])
def test_power_set_points_follow_the_drive_semantics(kind, fitted, fitted_gbt):
    fitted = fitted if kind == "physics+gbt" else fitted_gbt
    st, model = fitted.station, fitted.fit.emulator.power
    on = np.ones((1, st.n_pumps), bool)
    h = np.array([6.0])
    stop = st.control.power_stop_frac
    p = model.from_setpoint(np.array([[stop * 0.9, stop * 1.1, 0.6, 1.0, 0.49]]), on, h)[0]
    assert p[0] == 0.0  # below the stop fraction
    pmin = model.from_frequency(np.array([[0.0, 35.0, 45.0, 50.0, 0.0]]), on, h)[0, 1]  # same 3 running
    assert p[1] == pytest.approx(pmin, rel=0.05)  # a small set-point costs minimum speed
    assert p[2] == pytest.approx(0.6 * 110.0, rel=1e-3)  # physics: the drive's 33-point speed table
    assert p[3] < 110.0 and p[3] > p[2]  # 100 % is what maximum speed draws
    assert p[4] == 0.0  # fixed-speed pump below 0.5
    fixed_on = model.from_setpoint(np.array([[0, 0, 0, 0, 0.5]]), on, h)[0, 4]
    assert fixed_on == pytest.approx(model.from_frequency(np.array([[0, 0, 0, 0, 50.0]]), on, h)[0, 4])
    offline = model.from_setpoint(np.full((1, st.n_pumps), 0.8), np.zeros((1, st.n_pumps), bool), h)
    assert np.all(offline == 0)
    dry = model.from_setpoint(np.full((1, st.n_pumps), 0.8), on, np.array([st.levels.bottom_m - 0.1]))
    assert np.all(dry == 0)  # dry-run protection


def test_level_model_has_the_true_tank(fitted):
    """Mass balance: the default fit's response to a net inflow is the tank's, step_s/3600/area (±15 %)."""
    lv = fitted.fit.emulator.level
    st = fitted.station
    rise = lv.next_level_m(6.0, 11000.0, 10000.0) - lv.next_level_m(6.0, 10000.0, 10000.0)
    true_rise = 1000.0 * st.step_s / 3600.0 / st.tank.plan_area_m2
    assert rise == pytest.approx(true_rise, rel=0.15)
    assert lv.coef[1] == 1.0  # no mean reversion
    s = fitted.fit.scores
    assert s["level_method"] == "windows"
    assert s["level_net_inflow_slope"] == pytest.approx(s["level_net_inflow_slope_physics"], rel=0.15)
    # The multi-step score is in emulator.json and beats persistence by far.
    assert s["level_mae_cm_20_steps"] < 0.7 * s["level_mae_cm_20_steps_persistence"]


def test_save_load_round_trip_and_station_mismatch(fitted_gbt):
    fitted = fitted_gbt
    emu = load_emulator(fitted.model_dir, fitted.station)
    x = outflow_features(np.full((4, 5), 60.0), np.full(4, 6.0), emu.rated_kw)
    np.testing.assert_allclose(emu.booster.predict(x), fitted.fit.emulator.booster.predict(x))
    np.testing.assert_array_equal(emu.level.coef, fitted.fit.emulator.level.coef)
    other = fitted.station.model_copy(
        update={"control": fitted.station.control.model_copy(update={"step_s": 60.0})}
    )
    with pytest.raises(ModelError, match="step_s"):
        load_emulator(fitted.model_dir, other)
    fewer = fitted.station.model_copy(update={"pumps": fitted.station.pumps[:4]})
    with pytest.raises(ModelError, match="4"):
        load_emulator(fitted.model_dir, fewer)


def test_missing_model_folder_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="wetwell emulator fit"):
        load_emulator(tmp_path)
