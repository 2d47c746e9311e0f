"""System identification against the virtual station's true parameters, and the physics+gbt emulator beyond its data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from wetwell.config import load_station
from wetwell.data.episodes import load_episodes
from wetwell.data.ingest import ingest
from wetwell.emulator.checks import FITNESS_THRESHOLDS
from wetwell.emulator.fit import cut_steps, fit_emulator
from wetwell.emulator.identify import identify, pump_types, station_section_yaml
from wetwell.emulator.outflow import adapted_params, fit_outflow, one_leaf
from wetwell.emulator.power import POWER_CAP_FRAC
from wetwell.errors import DataError
from wetwell.station.plant import PhysicsStepModel
from wetwell.station.simulate import simulate_history, write_history

TWO_SIZES = Path(__file__).parent / "stations" / "two_sizes.yaml"


def _truth(station, t_pumps):
    """True parameters of the pumps of each type (the first pump of the type) and of the main."""
    p = station.pumps[t_pumps]
    h0, k = p.curve.coefficients
    return {
        "shutoff_head_m": h0,
        "k_s2_m5": k,
        "bep_flow_m3s": p.efficiency.bep_flow_m3s,
        "bep_efficiency": p.efficiency.bep_efficiency,
    }


def _assert_recovered(ident, station, rel):
    names, ptype = pump_types(station)
    assert ident.type_names == names
    assert ident.discharge_elevation_m == pytest.approx(station.rising_main.discharge_elevation_m, rel=rel)
    assert ident.friction_s2_m5 == pytest.approx(station.rising_main.friction_s2_m5, rel=2 * rel)
    for t in range(len(names)):
        truth = _truth(station, int(np.flatnonzero(ptype == t)[0]))
        for key, value in truth.items():
            got = float(getattr(ident, key)[t])
            assert got == pytest.approx(value, rel=rel), (
                f"type {names[t]}: {key} {got:.4g} vs true {value:.4g}"
            )


def test_identification_recovers_the_virtual_station(fitted):
    """From 40 noisy, irregularly sampled days (training episodes only): every parameter within 5 % (friction 10 %)."""
    ident = fitted.fit.emulator.identified
    assert ident is not None and ident.steady_steps > 1000
    _assert_recovered(ident, fitted.station, rel=0.05)
    # The physics alone explains the metered flow to about the meter's noise (1.5 % of ~8,000 m³/h).
    assert ident.outflow_mae_m3h < 200.0
    assert np.all(ident.power_mae_kw < 2.0)


@pytest.mark.parametrize("scale", [0.1, 10.0])
def test_identified_efficiency_stays_physical_on_inconsistent_power(fitted, scale):
    """Power records a tenth (an apparent efficiency of ~7) or ten times the truth: the efficiency
    fit is bounded to [0.2, 0.95] instead of reporting an impossible pump; the hydraulics, fitted
    from flows alone, do not move."""
    st = fitted.station
    ep = load_episodes(fitted.data_dir, st)
    train = ep.loc[ep["split"] == "train"]
    cols = [st.pump_columns(i)[0] for i in range(st.n_pumps)]
    ident = identify(train.assign(**{c: train[c] * scale for c in cols}), st)
    assert np.all((ident.bep_efficiency >= 0.2 - 1e-9) & (ident.bep_efficiency <= 0.95 + 1e-9))
    assert np.all(ident.bep_flow_m3s > 0)
    base = fitted.fit.emulator.identified
    np.testing.assert_allclose(ident.shutoff_head_m, base.shutoff_head_m, rtol=1e-6)
    # Neither drifts to the run-out floor's degenerate ratio (q_bep → 0 with η free).
    assert np.all(ident.bep_flow_m3s > 0.1 * base.bep_flow_m3s)


def test_station_section_is_a_valid_station_file_part(fitted, tmp_path):
    ident, st = fitted.fit.emulator.identified, fitted.station
    text = (fitted.model_dir / "identified.yaml").read_text()
    assert text == station_section_yaml(ident, st, str(fitted.data_dir / "episodes.parquet"))
    section = yaml.safe_load(text)
    assert section["rising_main"]["discharge_elevation_m"] == pytest.approx(
        ident.discharge_elevation_m, rel=1e-3
    )
    assert [p["name"] for p in section["pumps"]] == [p.name for p in st.pumps]
    # Pasted into the station file it validates, and the physics built from it is the identified one.
    data = yaml.safe_load(Path("stations/default.yaml").read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["rising_main"] = section["rising_main"]
    for pump, new in zip(data["pumps"], section["pumps"], strict=True):
        pump["curve"], pump["efficiency"] = new["curve"], new["efficiency"]
    path = tmp_path / "identified_station.yaml"
    path.write_text(yaml.safe_dump(data))
    st2 = load_station(path)
    assert st2.pumps[0].curve.coefficients[0] == pytest.approx(ident.shutoff_head_m[0], rel=1e-3)
    assert (fitted.model_dir / "identify_residuals.png").stat().st_size > 10_000


def test_outflow_and_power_follow_the_physics_at_full_power(fitted):
    """All pumps at full power (a combination the record rarely or never ran): within 3 % of the true physics."""
    st = fitted.station
    truth_model = PhysicsStepModel(st)
    on = np.ones(st.n_pumps, bool)
    levels = np.array([4.0, 6.0, 7.0])
    q_true, p_true = truth_model.outflow_power(levels, np.ones((1, st.n_pumps)), on)
    emu = fitted.fit.emulator
    p_kw = emu.power.from_setpoint(np.ones((3, st.n_pumps)), np.ones((3, st.n_pumps), bool), levels)
    np.testing.assert_allclose(p_kw.sum(axis=1), p_true[:, 0], rtol=0.03)
    q_hyb = emu.outflow_m3h(p_kw, levels)
    np.testing.assert_allclose(q_hyb, q_true[:, 0], rtol=0.03)


def test_physics_power_is_bounded_and_monotone_in_speed(fitted):
    power = fitted.fit.emulator.power
    st = fitted.station
    speeds = np.linspace(0.3, 1.0, 36)  # also below every drive's minimum: the physics still answers
    for n_run in range(1, st.n_pumps + 1):
        s = np.zeros((speeds.size, st.n_pumps))
        s[:, :n_run] = speeds[:, None]
        p = power.power_at_speed(s, np.full(speeds.size, 6.0))
        assert np.all(p >= 0.0) and np.all(p <= POWER_CAP_FRAC * power.rated_kw + 1e-9)
        assert np.all(np.diff(p[:, :n_run], axis=0) >= -1e-9), f"power falls with speed, {n_run} pumps"
    mf = fitted.fit.scores["min_freq_hz"]
    assert mf["agent"] == [min(a, b) for a, b in zip(mf["drive"], mf["data"], strict=True)]


def test_cut_steps_splits_episodes_where_rows_are_dropped():
    frame = pd.DataFrame({"episode_id": [0] * 100 + [1] * 40, "step": list(range(100)) + list(range(40))})
    keep = np.ones(140, bool)
    keep[50:55] = False  # episode 0 → two pieces of 50 and 45
    keep[100:115] = False  # episode 1 → one piece of 25 (< 30, dropped)
    out = cut_steps(frame, keep)
    sizes = out.groupby("episode_id").size().tolist()
    assert sizes == [50, 45]
    assert out.groupby("episode_id")["step"].apply(lambda s: list(s) == list(range(len(s)))).all()


def test_tree_sizes_adapt_to_rows_and_a_one_leaf_booster_is_seen():
    assert adapted_params(800) == {"min_data_in_leaf": 8, "num_leaves": 8, "min_data_in_bin": 3}
    assert adapted_params(100_000)["min_data_in_leaf"] == 40
    assert adapted_params(60)["num_leaves"] >= 2
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 1, (300, 2))
    assert one_leaf(fit_outflow(x, np.full(300, 5.0)))
    assert not one_leaf(fit_outflow(x, 100 * x[:, 0] + x[:, 1]))


def test_too_little_steady_running_is_a_clear_error(fitted):
    ep = load_episodes(fitted.data_dir, fitted.station)
    with pytest.raises(DataError, match="steady speed in"):
        identify(ep.iloc[:25], fitted.station, source="few.parquet")


@pytest.fixture(scope="module")
def two_sizes(tmp_path_factory):
    """Our own station: pumps of two sizes (110 and 75 kW, one fixed-speed), a 15-min step; 60 simulated days."""
    st = load_station(TWO_SIZES)
    root = tmp_path_factory.mktemp("two_sizes")
    write_history(simulate_history(st, days=60, seed=1), root / "history.parquet")
    ingest(root / "history.parquet", st, root / "data", min_steps=50)
    return st, root


def test_two_pump_sizes_and_a_15_min_step(two_sizes):
    st, root = two_sizes
    assert st.step_s == 900 and len({p.rated_power_kw for p in st.pumps}) == 2
    ep = load_episodes(root / "data", st)
    ident = identify(ep.loc[ep["split"] == "train"], st)
    _assert_recovered(ident, st, rel=0.05)
    # Storms cut from the training part: the test rows above the training range follow the physics,
    # the pure GBT on the same split saturates.
    fit = fit_emulator(
        root / "data", st, root / "model", drift_windows=4, compare=True, train_max_flow_m3h=8000.0
    )
    s = fit.scores
    assert s["outflow_rows_above_train_max"] > 20
    assert s["outflow_nmae"] < 0.03 and s["outflow_nmae_above_train_max"] < 0.03
    gbt = s["compare"]["gbt"]
    assert gbt["outflow_nmae_above_train_max"] > 2 * s["outflow_nmae_above_train_max"]
    assert abs(s["rules_vs_record"]["energy_gap_frac"]) < 0.05
    assert abs(s["rules_vs_record"]["level_mean_gap_m"]) < 0.2
    # Most test steps lie above the cut: the envelope check says so.
    assert s["outside_envelope"]["outflow"] > FITNESS_THRESHOLDS["outside_envelope_frac"]
    assert not s["fitness"]["fit"]
