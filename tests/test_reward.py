"""The one reward and the one alarm definition, against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from wetwell.alarm import above_alarm, dry_running, events, in_band
from wetwell.control.ppo.train import PPOConfig, train
from wetwell.reward import Reward, RewardWeights, StepOutcome, load_reward, started_pumps
from wetwell.service.log import reward_terms
from wetwell.stages import build_envs


def test_alarm_conditions_by_hand(station):
    lv = station.levels  # band 3.0 … 7.2, alarm 7.2
    h = np.array([2.9, 3.0, 6.0, 7.2, 7.25])
    assert in_band(h, lv).tolist() == [False, True, True, True, False]
    assert above_alarm(h, lv).tolist() == [False, False, False, False, True]
    assert above_alarm(h, lv, margin_m=0.1).tolist() == [False, False, False, True, True]
    assert dry_running(h, lv).tolist() == [True, False, False, False, False]
    assert events([True, True, False, True]) == 2 and events([False, True]) == 1 and events([]) == 0


def test_reward_terms_by_hand(station):
    rw = Reward.for_station(station, {"c2": 0.4, "start_cost": 0.5, "c_price": 2.0})
    p = np.zeros((3, station.n_pumps))
    p[1, :] = station.installed_power_kw / station.n_pumps  # every pump at its share: ΣP = installed
    step = StepOutcome(
        np.array([6.0, 6.0, 2.9]), p.sum(axis=1), np.array([0, 2, 0]), np.array([0.0, 1.0, 0.0])
    )
    np.testing.assert_allclose(rw(step), [3.0, 3.0 - 0.4 - 1.0, -600.0])  # no price given: no price term
    priced = StepOutcome(
        step.level_m, step.total_power_kw, step.started, np.array([0.0, 10.0, 0.0]), np.array([0.1, 0.1, 0.1])
    )
    assert rw.terms(priced)["price"].tolist() == pytest.approx([0.0, -2.0, 0.0])
    assert started_pumps([[1, 0, 2]], [[0, 0, 1]]).tolist() == [1]
    assert Reward.from_dict(rw.to_dict()) == rw
    with pytest.raises(ValueError):
        RewardWeights(c2=-1.0)


def test_trained_reward_is_saved_and_logged(station, tmp_path):
    """The reward a policy learned is recorded beside it, and the service's log scores with it."""
    cfg = PPOConfig.validated(
        {"iterations": 2, "eval_every": 1, "reward.c2": 4.0, "reward.start_cost": 0.5}, "test"
    )
    env, eval_env = build_envs(cfg, toy=True, station=station)
    result = train(env, eval_env, cfg, tmp_path / "run", progress=False)
    got = load_reward(result.policy_dir, station)
    assert got == env.reward and got.weights.c2 == 4.0 and got.weights.start_cost == 0.5
    power = np.full(station.n_pumps, 60.0)
    r_level, r_power, r = reward_terms(6.0, power, station, got, started=1)
    assert (r_level, r_power) == (3.0, pytest.approx(-300.0 / station.installed_power_kw))
    assert r == pytest.approx(3.0 + 4.0 * r_power - 0.5)
    # Without the trained reward the log falls back to the paper's weights: a different number.
    assert reward_terms(6.0, power, station)[2] == pytest.approx(3.0 + 0.4 * r_power)


def test_cost_objective_prices_the_power_term_at_the_tariff(station):
    from wetwell.config import load_station
    from wetwell.errors import ConfigError, ModelError
    from wetwell.reward import reference_price

    motors = load_station("stations/default_motors.yaml")
    # 2024 has 262 weekdays of 16 peak hours (0.16) among 8784 hours; the rest at 0.08.
    ref = (262 * 16 * 0.16 + (8784 - 262 * 16) * 0.08) / 8784
    assert reference_price(motors) == pytest.approx(ref)
    rw = Reward.for_station(motors, {"c2": 0.4, "objective": "cost"})
    full = np.array([motors.installed_power_kw] * 2)
    step = StepOutcome(np.array([6.0, 6.0]), full, None, None, np.array([0.08, 0.16]))
    np.testing.assert_allclose(rw.terms(step)["power"], [-0.4 * 0.08 / ref, -0.4 * 0.16 / ref])
    # at a constant price equal to the mean the paper's energy term comes back
    energy = Reward.for_station(motors, {"c2": 0.4})
    flat = StepOutcome(step.level_m, full, None, None, np.array([ref, ref]))
    np.testing.assert_allclose(rw(flat), energy(flat))
    assert Reward.from_dict(rw.to_dict()) == rw
    old = energy.to_dict()
    del old["price_ref_per_kwh"]  # a reward.json from before prices still loads
    assert Reward.from_dict(old) == energy
    with pytest.raises(ModelError, match="needs the step's energy price"):
        rw(StepOutcome(step.level_m, full))
    with pytest.raises(ConfigError, match="has no tariff"):
        Reward.for_station(station, {"objective": "cost"})
