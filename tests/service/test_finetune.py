"""`wetwell control finetune`: a worn-pump log refits the emulator, PPO continues, a decision is written.

Real parts at small sizes: 20 simulated days of the unworn station (the running emulator and a
2-iteration policy), 20 days of the same station with pumps 20 % less efficient logged in the
service's schema, then the whole fine-tune with 2 PPO iterations.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from wetwell.config import Station, default_station_path, station_from_dict
from wetwell.control.ppo.policy import load_policy
from wetwell.control.ppo.protocol import EvalStats
from wetwell.control.ppo.train import PPOConfig, train
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetyLimits
from wetwell.data.ingest import ingest
from wetwell.emulator.env import make_batched_env
from wetwell.emulator.fit import fit_emulator
from wetwell.emulator.model import load_emulator
from wetwell.errors import ConfigError, DataError
from wetwell.service.finetune import (
    DECISION_JSON,
    finetune,
    log_record,
    promotion_decision,
    trajectory_record,
    write_service_log,
)
from wetwell.service.tags import load_tagmap
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.scada import maintenance_online
from wetwell.station.simulate import run_closed_loop, simulate_history, write_history

WEAR = 0.2
SMALL = dict(
    iterations=2, timesteps_per_update=100, gae_horizon=20, minibatch_size=50, epochs=2, eval_every=1
)


@dataclass(frozen=True)
class Setup:
    station: Station
    root: Path
    data_dir: Path
    model_dir: Path
    policy_dir: Path
    log: Path
    worn: pd.DataFrame


def _station() -> Station:
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["scada"]["gap_tolerance_s"] = 1200  # bridge the recorder's 20-min intervals
    return station_from_dict(data, "test station")


def _worn_record(st: Station, days: float, seed: int) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    n = int(days * 86400 / st.step_s)
    start = pd.Timestamp("2024-03-01", tz="UTC")
    q = generate_intake(st.virtual.intake, start, n, st.step_s, rng)["inflow_m3h"].to_numpy()
    online = maintenance_online(n, st.n_pumps, st.step_s, st.virtual.maintenance, rng)
    traj = run_closed_loop(VirtualStation(st, wear_frac=WEAR), RuleController(), q, online, 6.0)
    return trajectory_record(traj, st, start)


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> Setup:
    st = _station()
    root = tmp_path_factory.mktemp("finetune")
    sim = simulate_history(st, days=20, seed=3)
    write_history(sim, root / "history.parquet")
    ingest(root / "history.parquet", st, root / "data")
    fit_emulator(root / "data", st, root / "model", checks=False)
    cfg = PPOConfig(**SMALL)  # type: ignore[arg-type]
    common = dict(data_dir=root / "data", emulator_dir=root / "model", forecasts="none", station=st)
    train(make_batched_env(n_envs=cfg.n_envs, **common), None, cfg, root / "run", progress=False)
    worn = _worn_record(st, days=20, seed=5)
    log = write_service_log(root / "log.sqlite", worn, st)
    return Setup(st, root, root / "data", root / "model", root / "run" / "policy", log, worn)


def test_log_record_reads_back_the_raw_values(setup: Setup) -> None:
    rec = log_record(setup.log, setup.station, load_tagmap(default_tagmap(), setup.station))
    assert len(rec) == len(setup.worn)
    cols = list(setup.station.canonical_columns)
    np.testing.assert_allclose(rec[cols].to_numpy(float), setup.worn[cols].to_numpy(float))
    step = rec["timestamp"].diff().dt.total_seconds().to_numpy()[1:]
    np.testing.assert_allclose(step, setup.station.step_s, atol=1e-3)


def default_tagmap() -> Path:
    from wetwell.service.tags import default_tagmap_path

    return default_tagmap_path()


def test_finetune_refits_trains_and_decides(setup: Setup, tmp_path: Path) -> None:
    st = setup.station
    tags = load_tagmap(default_tagmap(), st)
    res = finetune(
        setup.log, setup.policy_dir, setup.model_dir, tmp_path / "out", st, tags, iterations=2, seed=1
    )
    # The refit sees the worn pumps: the same power configurations deliver less water.
    old_em = load_emulator(setup.model_dir, st)
    new_em = load_emulator(tmp_path / "out" / "emulator", st)
    pcols = [st.pump_columns(i)[0] for i in range(st.n_pumps)]
    running = setup.worn[pcols].to_numpy(float)
    sel = running.sum(axis=1) > 0
    power, level = running[sel][::20], setup.worn["level_m"].to_numpy(float)[sel][::20]
    ratio = new_em.outflow_m3h(power, level).mean() / old_em.outflow_m3h(power, level).mean()
    assert ratio < 0.95, f"refit outflow / original outflow at the same power = {ratio:.3f}"

    doc = json.loads((tmp_path / "out" / DECISION_JSON).read_text())
    assert doc == res.decision
    for who in ("running", "candidate"):
        assert {"alarms", "energy_kwh"} <= set(doc[who])
        assert doc[who]["energy_kwh"] > 0
    old = EvalStats(0.0, doc["running"]["alarms"], doc["running"]["energy_kwh"], 0)
    new = EvalStats(0.0, doc["candidate"]["alarms"], doc["candidate"]["energy_kwh"], 0)
    assert doc["promoted"] is promotion_decision(old, new)[0] is res.promoted
    assert (tmp_path / "out" / "policy" / "policy.json").is_file() is res.promoted
    assert doc["ppo"]["iterations"] == 2
    assert doc["supervised"] is False
    assert (
        json.loads((Path(res.decision["candidate"]["policy"]) / "policy.json").read_text())["supervisor"]
        is None
    )


def test_a_supervised_policy_is_finetuned_under_its_limits(setup: Setup, tmp_path: Path) -> None:
    """A policy trained under the supervisor keeps its limits: the candidate records the same ones."""
    st = setup.station
    limits = SafetyLimits(max_delta_frac=0.25)  # not the default, so a dropped setting shows
    cfg = PPOConfig(**SMALL)  # type: ignore[arg-type]
    common = dict(data_dir=setup.data_dir, emulator_dir=setup.model_dir, forecasts="none", station=st)
    env = make_batched_env(n_envs=cfg.n_envs, supervisor=limits, **common)
    train(env, None, cfg, tmp_path / "run", progress=False)
    running = json.loads((tmp_path / "run" / "policy" / "policy.json").read_text())["supervisor"]
    assert running == limits.model_dump(mode="json")
    tags = load_tagmap(default_tagmap(), st)
    res = finetune(
        setup.log, tmp_path / "run" / "policy", setup.model_dir, tmp_path / "out", st, tags, iterations=1
    )
    assert res.decision["supervised"] is True
    candidate = Path(res.decision["candidate"]["policy"]) / "policy.json"
    assert json.loads(candidate.read_text())["supervisor"] == running


def test_warm_start_begins_from_the_running_policy(setup: Setup, tmp_path: Path) -> None:
    st = setup.station
    # A learning rate too small to move anything: the saved policy must come back unchanged.
    cfg = PPOConfig(**{**SMALL, "iterations": 1, "learning_rate": 1e-30})  # type: ignore[arg-type]
    env = make_batched_env(
        data_dir=setup.data_dir, emulator_dir=setup.model_dir, forecasts="none", n_envs=cfg.n_envs, station=st
    )
    out = train(env, None, cfg, tmp_path / "warm", progress=False, init_policy=setup.policy_dir)
    a, b = load_policy(setup.policy_dir), load_policy(out.policy_dir)
    for name, w in a.weights.items():
        np.testing.assert_allclose(b.weights[name], w, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(b.obs_mean, a.obs_mean, rtol=1e-3, atol=1e-3)
    cold = train(env, None, cfg, tmp_path / "cold", progress=False)
    assert not np.allclose(load_policy(cold.policy_dir).weights["pi_w0"], a.weights["pi_w0"])


def test_warm_start_from_a_policy_reading_fewer_inputs(setup: Setup, tmp_path: Path) -> None:
    """An agent with perfect forecasts started from the agent without: it acts as that agent at
    iteration 0 (the forecast columns start at zero weight), and learns on from there."""
    st = setup.station
    cfg = PPOConfig(**{**SMALL, "iterations": 1, "learning_rate": 1e-30})  # type: ignore[arg-type]
    common = dict(data_dir=setup.data_dir, emulator_dir=setup.model_dir, station=st)
    env = make_batched_env(forecasts="perfect", n_envs=cfg.n_envs, **common)
    out = train(env, None, cfg, tmp_path / "warm", progress=False, init_policy=setup.policy_dir)
    base, warm = load_policy(setup.policy_dir), load_policy(out.policy_dir)
    new = [n for n in warm.meta.obs_names if n not in base.meta.obs_names]
    assert new and all(n.startswith("fc_true_k") for n in new)
    # observations of the perfect-forecast env, read by name for the agent without forecasts
    rows = env.reset(np.random.default_rng(4))
    names = list(warm.meta.obs_names)
    shared = [names.index(n) for n in base.meta.obs_names]
    np.testing.assert_allclose(warm.act(rows), base.act(rows[:, shared]), rtol=1e-5, atol=1e-6)
    assert np.abs(warm.weights["pi_w0"][[names.index(n) for n in new]]).max() < 1e-6
    # with a real learning rate the forecast columns get weight
    cfg2 = PPOConfig(**{**SMALL, "iterations": 2})  # type: ignore[arg-type]
    env2 = make_batched_env(forecasts="perfect", n_envs=cfg2.n_envs, **common)
    moved = load_policy(
        train(env2, None, cfg2, tmp_path / "on", progress=False, init_policy=setup.policy_dir).policy_dir
    )
    assert np.abs(moved.weights["pi_w0"][[names.index(n) for n in new]]).max() > 1e-4
    # the other way round is refused: the agent without forecasts cannot read fc_true_*
    with pytest.raises(ConfigError, match="does not have"):
        train(
            make_batched_env(forecasts="none", n_envs=cfg.n_envs, **common),
            None,
            cfg,
            tmp_path / "x",
            progress=False,
            init_policy=out.policy_dir,
        )


def test_promotion_rule() -> None:
    s = EvalStats
    assert promotion_decision(s(0, 3, 100, 1), s(0, 2, 999, 1))[0]  # fewer alarms wins
    assert not promotion_decision(s(0, 2, 100, 1), s(0, 3, 1, 1))[0]
    assert promotion_decision(s(0, 2, 100, 1), s(0, 2, 100, 1))[0]  # no worse
    assert not promotion_decision(s(0, 2, 100, 1), s(0, 2, 100.5, 1))[0]


def test_too_short_a_log_is_refused(setup: Setup, tmp_path: Path) -> None:
    st = setup.station
    short = write_service_log(tmp_path / "short.sqlite", setup.worn.iloc[:100], st)
    tags = load_tagmap(default_tagmap(), st)
    with pytest.raises(DataError, match=r"100 logged steps.*needs at least 5040"):
        finetune(short, setup.policy_dir, setup.model_dir, tmp_path / "o", st, tags)
    assert not (tmp_path / "o").exists()
