"""The service logs the reward the running policy was trained with, not the paper's default."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
from service_helpers import make_server, rows

from wetwell.config import Station
from wetwell.control.ppo.policy import PolicyMeta, save_policy
from wetwell.observation import ObsLayout
from wetwell.reward import Reward, RewardWeights, save_reward
from wetwell.service.runner import build_service
from wetwell.service.tags import TagMap


def _random_policy(station: Station, out: Path, seed: int) -> Path:
    """A policy folder like training writes (weights, layout, reward.json), with random weights."""
    names = ObsLayout.standard(station, "none", 0).names
    n, h = station.n_pumps, 16
    rng = np.random.default_rng(seed)
    weights = {
        "pi_w0": rng.normal(scale=1.5, size=(len(names), h)),
        "pi_b0": rng.normal(size=h),
        "pi_out_w": rng.normal(scale=1.5, size=(h, 2 * n)),
        "pi_out_b": np.zeros(2 * n),
    }
    mean = np.zeros(len(names))
    std = np.ones(len(names))
    std[names.index("level_m")] = 0.3  # level moves the policy: the pumps switch as it changes
    meta = PolicyMeta(station.name, n, station.step_s, names, (h,), 5.0)
    d = save_policy(out, weights, mean, std, meta)
    trained = RewardWeights(r_plus=2.0, r_minus=-500.0, c1=1.5, c2=4.0, start_cost=0.7)
    save_reward(d, Reward.for_station(station, trained))
    return d


def test_a_control_run_logs_the_trained_reward(
    station: Station, tagmap: TagMap, pki: Path, tmp_path: Path
) -> None:
    policy = _random_policy(station, tmp_path / "run" / "policy", seed=3)
    db = tmp_path / "log.sqlite"

    async def main() -> None:
        async with make_server(station, pki) as server:
            service = build_service(
                station=station,
                tags=tagmap,
                policy=str(policy.parent),  # the run folder, as an operator gives it
                log=db,
                endpoint=server.endpoint,
                steps=120,
                speedup=2400.0,
            )
            await service.run()

    asyncio.run(main())
    got = rows(db)
    assert len(got) == 120
    # Independent arithmetic from the trained weights (reward.json), not through Reward.
    doc = json.loads((policy / "reward.json").read_text())
    w = doc["weights"]
    low, high, installed = doc["band_low_m"], doc["band_high_m"], doc["installed_power_kw"]
    prev = None
    starts = 0
    for r in got:
        power = np.array(json.loads(r["state_json"])["power_kw"], dtype=float)
        started = 0 if prev is None else int(((power > 0) & (prev <= 0)).sum())
        starts += started
        prev = power
        level_term = w["r_plus"] if low <= r["level_m"] <= high else w["r_minus"]
        expected = w["c1"] * level_term - w["c2"] * power.sum() / installed - w["start_cost"] * started
        assert r["reward"] is not None
        np.testing.assert_allclose(r["reward"], expected, rtol=1e-9, atol=1e-9)
    assert starts > 0, "the run must start a pump, or the start price is untested"
    config = json.loads(
        next(iter(rows(db, "SELECT config_json FROM runs ORDER BY run_id DESC LIMIT 1")))["config_json"]
    )
    assert config["reward"] == doc


def test_a_station_with_a_tariff_sees_and_logs_its_prices(tagmap: TagMap, pki: Path, tmp_path: Path) -> None:
    """The observation carries the station time and this step's price as published (the tariff's)."""
    import pandas as pd

    from wetwell.config import load_station
    from wetwell.tariff import step_prices

    station = load_station(Path(__file__).parents[2] / "stations" / "default_motors.yaml")
    assert station.tariff is not None
    db = tmp_path / "log.sqlite"
    start = pd.Timestamp("2024-01-15 06:30", tz="UTC")  # a Monday, across 07:00 local (the day rate)

    async def main() -> None:
        async with make_server(station, pki) as server:
            service = build_service(
                station=station,
                tags=tagmap,
                policy="rules",
                log=db,
                endpoint=server.endpoint,
                steps=40,
                speedup=2400.0,
                clock_start=start,
            )
            await service.run()

    asyncio.run(main())
    got = rows(db)
    times = pd.DatetimeIndex([json.loads(r["state_json"])["station_time"] for r in got])
    logged = np.array([json.loads(r["state_json"])["price_per_kwh"][0] for r in got])
    np.testing.assert_allclose(logged, step_prices(station.tariff, times, station.step_s))
    assert len(np.unique(logged)) == 2, "the run crosses a change of rate"
