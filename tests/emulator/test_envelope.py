"""The training envelope in every emulator run: kept with the model, shares of visited steps, training watch."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wetwell.control.ppo.protocol import BatchedEnv
from wetwell.control.rules import RuleController
from wetwell.data.episodes import load_episodes
from wetwell.emulator.checks import EnvelopeWatch, envelope_masks, envelope_share, run_envelope_share
from wetwell.emulator.env import BatchedWetWellEnv, EnvConfig
from wetwell.emulator.envelope import Envelope, combo_codes, combos
from wetwell.emulator.episodes import load_bank
from wetwell.emulator.model import load_emulator
from wetwell.emulator.plant import EmulatorPlant
from wetwell.errors import ModelError
from wetwell.station.simulate import run_closed_loop


def _train_arrays(fitted):
    st = fitted.station
    ep = load_episodes(fitted.data_dir, st)
    train = ep.loc[ep["split"] == "train"]
    power = train[[st.pump_columns(i)[0] for i in range(st.n_pumps)]].to_numpy(dtype=float)
    freq = np.nan_to_num(train[[st.pump_columns(i)[1] for i in range(st.n_pumps)]].to_numpy(dtype=float))
    return train, power, freq


def test_the_envelope_is_saved_with_the_model(fitted):
    emu = load_emulator(fitted.model_dir)
    assert emu.envelope is not None and emu.envelope == fitted.fit.emulator.envelope
    assert emu.envelope.to_json() == fitted.fit.scores["envelope"]
    assert Envelope.from_json(emu.envelope.to_json()) == emu.envelope


def test_combination_codes_match_the_strings():
    rng = np.random.default_rng(0)
    run = rng.random((200, 7)) > 0.5
    assert [int(c[::-1], 2) for c in combos(run)] == combo_codes(run).tolist()


def test_training_steps_lie_inside_and_shifted_steps_outside(fitted):
    emu = fitted.fit.emulator
    train, power, freq = _train_arrays(fitted)
    level, q = train["level_m"].to_numpy(), train["outflow_m3h"].to_numpy()
    inside = envelope_share(emu, level, power, q, freq)
    assert inside["any"] == 0.0 and inside["steps"] == len(train)
    # The same steps checked by the frame method of the envelope give the same shares.
    assert emu.envelope.outside(train, fitted.station) == inside
    high = envelope_share(emu, level + 20.0, power, q, freq)
    assert high["level"] == 1.0 and high["any"] == 1.0 and high["outflow"] == 0.0
    # Frequencies from the emulator's own power model (no freq given): the recorded power of a
    # training step maps back inside its speed range (within the slack) on almost every step.
    derived = envelope_share(emu, level[:3000], power[:3000], q[:3000])
    assert derived["speed"] < 0.02
    masks = envelope_masks(emu, level[:50], power[:50] * 3.0, None, freq[:50] * 1.5)
    assert masks["speed"][(freq[:50] > 0).any(axis=1)].all()


def test_a_rules_run_on_a_bigger_storm_is_outside(fitted):
    emu = fitted.fit.emulator
    bank = load_bank(fitted.data_dir, fitted.station, "none").select("test")
    rows = slice(int(bank.start[0]), int(bank.start[0]) + 600)
    level0 = float(bank.level_m[rows.start])
    calm = run_closed_loop(
        EmulatorPlant(emu), RuleController(), bank.inflow_m3h[rows], bank.online[rows], level0
    )
    storm = run_closed_loop(
        EmulatorPlant(emu), RuleController(), bank.inflow_m3h[rows] * 3.0, bank.online[rows], level0
    )
    a, b = run_envelope_share(emu, calm, level0), run_envelope_share(emu, storm, level0)
    assert a["steps"] == b["steps"] == 600
    assert b["outflow"] > a["outflow"] + 0.2 and b["any"] > 0.2
    # By hand: the storm's outflow above the training range, step by step.
    above = storm["outflow_m3h"].to_numpy() > emu.envelope.outflow_m3h[1]
    assert b["outflow"] >= above.mean()


def test_an_emulator_without_envelope_is_refused(fitted):
    bare = dataclasses.replace(fitted.fit.emulator, envelope=None)
    with pytest.raises(ModelError, match="no training envelope"):
        envelope_share(bare, [5.0], [[0.0] * fitted.station.n_pumps])


def test_envelope_watch_counts_the_training_steps(fitted):
    emu = fitted.fit.emulator
    bank = load_bank(fitted.data_dir, fitted.station, "none").select("train")
    rng = np.random.default_rng(0)
    actions = rng.random((30, 16, fitted.station.n_pumps))
    plain = BatchedWetWellEnv(emu, bank, EnvConfig(), 16, seed=3)
    watched = EnvelopeWatch(BatchedWetWellEnv(emu, bank, EnvConfig(), 16, seed=3), every=1)
    assert isinstance(watched, BatchedEnv)
    np.testing.assert_array_equal(plain.reset(), watched.reset())
    for a in actions:
        o1, r1, *_ = plain.step(a)
        o2, r2, *_ = watched.step(a)
        np.testing.assert_array_equal(o1, o2)  # the watch changes nothing the trainer sees
        np.testing.assert_array_equal(r1, r2)
    share = watched.share()
    assert share["steps"] == 30 * 16 and 0.0 <= share["any"] <= 1.0
    # An envelope that holds no level at all puts every step outside; one that holds everything, none.
    tight = dataclasses.replace(emu.envelope, level_m=(-2.0, -1.0))
    wide = Envelope(
        (-1.0, 1e9),
        (-1.0, 100.0),
        [(0.0, 1000.0)] * fitted.station.n_pumps,
        combos(
            np.array(
                [
                    [(c >> i) & 1 for i in range(fitted.station.n_pumps)]
                    for c in range(2**fitted.station.n_pumps)
                ],
                bool,
            )
        ),
    )
    for env, expected in ((tight, 1.0), (wide, 0.0)):
        w = EnvelopeWatch(
            BatchedWetWellEnv(dataclasses.replace(emu, envelope=env), bank, EnvConfig(), 16), every=2
        )
        w.reset()
        for a in actions:
            w.step(a)
        assert w.share()["any"] == expected and w.share()["steps"] == 15 * 16
