"""Fitness checks: each warning tripped by a deliberately unfit emulator; the CLI's warning and `wetwell train`'s refusal."""

from __future__ import annotations

import dataclasses
import json
import shutil

import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.data.episodes import load_episodes
from wetwell.emulator.checks import (
    FITNESS_THRESHOLDS,
    Envelope,
    fitness,
    open_loop_drift,
    require_fit,
    rules_vs_record,
)
from wetwell.emulator.commands import print_fitness
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.model import Emulator
from wetwell.emulator.outflow import fit_outflow, one_leaf
from wetwell.emulator.power import PhysicsPowerModel
from wetwell.errors import ModelError


def _failed(fit):
    return {c["check"] for c in fit["checks"] if not c["ok"]}


def _with_physics(fitted, **scale):
    """The fitted emulator with its identified physics changed: ``k`` and ``eta`` scale the curves."""
    emu = fitted.fit.emulator
    ident = emu.identified
    bad = dataclasses.replace(
        ident,
        k_s2_m5=ident.k_s2_m5 * scale.get("k", 1.0),
        bep_efficiency=ident.bep_efficiency * scale.get("eta", 1.0),
    )
    power = PhysicsPowerModel.build(bad.station(fitted.station), emu.power.min_speed)
    return Emulator.build(fitted.station, emu.booster, emu.level, power, bad)


@pytest.fixture(scope="module")
def test_bank(fitted):
    """The test episodes, each cut to its first 1,500 steps (two days; seconds per closed-loop run)."""
    bank = load_bank(fitted.data_dir, fitted.station, "none").select("test")
    return dataclasses.replace(bank, length=np.minimum(bank.length, 1500))


def test_the_fitted_emulator_is_fit(fitted):
    fit = fitted.fit.scores["fitness"]
    assert fit["fit"], fit
    assert {c["check"] for c in fit["checks"]} == {*FITNESS_THRESHOLDS, "outflow_booster"}
    on_disk = json.loads((fitted.model_dir / "emulator.json").read_text())
    assert on_disk["fitness"] == fit


def test_energy_gap_trips_on_an_emulator_with_wrong_efficiency(fitted, test_bank):
    """Pumps 30 % less efficient than identified: the same water costs ~40 % more energy."""
    bad = _with_physics(fitted, eta=0.7)
    rv = rules_vs_record(bad, test_bank)
    assert rv["energy_gap_frac"] > FITNESS_THRESHOLDS["energy_gap_frac"]
    assert "energy_gap_frac" in _failed(fitness({"rules_vs_record": rv}))


def test_level_gap_and_drift_trip_on_an_emulator_whose_pumps_deliver_too_little(fitted, test_bank):
    """Pump curves 8× steeper (less than half the flow): the rules cannot hold the level, drift grows."""
    bad = _with_physics(fitted, k=8.0)
    rv = rules_vs_record(bad, test_bank)
    assert abs(rv["level_mean_gap_m"]) > FITNESS_THRESHOLDS["level_mean_gap_m"]
    drift = open_loop_drift(bad, test_bank, max_windows=4)
    assert drift["level_rms_m_at_200"] > FITNESS_THRESHOLDS["drift_m_at_200"]
    failed = _failed(fitness({"rules_vs_record": rv, "open_loop_drift": drift}))
    assert {"level_mean_gap_m", "drift_m_at_200"} <= failed


def test_envelope_share_trips_outside_the_training_data(fitted):
    st = fitted.station
    ep = load_episodes(fitted.data_dir, st)
    train, test = ep.loc[ep["split"] == "train"], ep.loc[ep["split"] == "test"]
    env = Envelope.of(train, st)
    inside = env.outside(train, st)
    assert inside["any"] == 0.0
    shifted = test.assign(level_m=test["level_m"] + 5.0, outflow_m3h=test["outflow_m3h"] * 3.0)
    out = env.outside(shifted, st)
    assert out["level"] > 0.99 and out["outflow"] > 0.5
    assert "outside_envelope_frac" in _failed(fitness({"outside_envelope": out}))
    # An unseen combination of pumps counts as outside.
    fcol = [st.pump_columns(i)[1] for i in range(st.n_pumps)]
    allrun = test.copy()
    allrun[fcol] = 50.0
    if "11111" not in env.combinations:
        assert env.outside(allrun, st)["combination"] == 1.0


def test_one_leaf_booster_trips():
    rng = np.random.default_rng(0)
    booster = fit_outflow(rng.uniform(0, 1, (200, 2)), np.zeros(200))
    assert one_leaf(booster)
    assert _failed(fitness({"outflow_booster_one_leaf": True})) == {"outflow_booster"}
    assert fitness({})["fit"]  # nothing measured: nothing fails
    console = Console(record=True, width=120)
    assert not print_fitness({"fitness": fitness({"outflow_booster_one_leaf": True})}, console)
    assert "outflow_booster = one leaf" in console.export_text()


def test_cli_warning_and_train_refuses_an_unfit_emulator(fitted, tmp_path):
    scores = json.loads((fitted.model_dir / "emulator.json").read_text())
    rv = scores["rules_vs_record"]
    scores["rules_vs_record"] = {**rv, "energy_gap_frac": 0.26}  # as the real station's 2.6x would
    scores["fitness"] = fitness(scores)
    console = Console(record=True, width=120)
    assert not print_fitness(scores, console)
    text = console.export_text()
    assert "NOT FIT TO TRAIN ON" in text and "energy_gap_frac = 0.26" in text

    unfit = tmp_path / "unfit"
    shutil.copytree(fitted.model_dir, unfit)
    (unfit / "emulator.json").write_text(json.dumps(scores))
    with pytest.raises(ModelError, match="--accept-unfit"):
        require_fit(unfit)
    assert require_fit(unfit, accept_unfit=True) == scores["fitness"]
    result = CliRunner().invoke(
        app,
        ["train", "--data", str(fitted.data_dir), "--emulator", str(unfit), "--out", str(tmp_path / "run")],
    )
    assert result.exit_code == 2
    assert "not fit to train on" in result.output and "--accept-unfit" in result.output
    assert not (tmp_path / "run").exists()
