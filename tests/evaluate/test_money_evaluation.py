"""Money and motors end to end: a cost-trained agent on ``default_motors``, evaluated and served.

One small chain through the CLI (simulate → ingest → emulator → ``wetwell train --objective cost
--clock --price-steps 3`` → ``wetwell evaluate``) on the default station with the two-rate
tariff, motor limits, the daily clean-out and an outflow limit; the checks reckon the tariff by
hand (local time with the standard library's zones, not ``wetwell.tariff``).
"""

from __future__ import annotations

import asyncio
import json
import sys
from datetime import UTC
from pathlib import Path
from zoneinfo import ZoneInfo

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from wetwell.cli import app
from wetwell.config import default_station_path, load_station
from wetwell.control.base import Observation
from wetwell.control.ppo.policy import load_policy_controller
from wetwell.evaluate.kpis import FIGURES, MONEY_FIGURES
from wetwell.observation import ObsLayout

MOTORS = default_station_path().parent / "default_motors.yaml"
CAP_M3H = 11000.0
PRICE_STEPS = 3


def _invoke(*args: str) -> str:
    res = CliRunner().invoke(app, list(args))
    assert res.exit_code == 0, res.output
    return res.output


def _hand_price(t: pd.Timestamp) -> float:
    """default_motors' table: 0.16 EUR/kWh Mon–Fri 07–23 Lisbon time, else 0.08."""
    local = t.to_pydatetime().astimezone(ZoneInfo("Europe/Lisbon"))
    return 0.16 if local.weekday() < 5 and 7 <= local.hour < 23 else 0.08


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    d = tmp_path_factory.mktemp("money")
    st = d / "station.yaml"
    st.write_text(
        f"extends: {MOTORS}\nname: motors_test\noutflow_max_m3h: {CAP_M3H}\n"
        "virtual: {recorder: {outages_per_year: 1500}}\n"
    )
    _invoke("simulate", "--station", str(st), "--days", "4", "--seed", "3", "--out", str(d / "h.parquet"))
    # outages split the record into short episodes; a tenth of the steps in test keeps it quick
    _invoke(
        "ingest", str(d / "h.parquet"), "--station", str(st), "--out", str(d / "data"), "--test-frac", "0.1"
    )
    _invoke(
        "emulator",
        "fit",
        "--station",
        str(st),
        "--data",
        str(d / "data"),
        "--out",
        str(d / "em"),
        "--no-drift",
    )
    line = _invoke(
        "train",
        "--data",
        str(d / "data"),
        "--emulator",
        str(d / "em"),
        "--forecasts",
        "none",
        "--out",
        str(d / "runs" / "none"),
        "--iterations",
        "1",
        "--no-progress",
        "--objective",
        "cost",
        "--clock",
        "--price-steps",
        str(PRICE_STEPS),
        "--accept-unfit",  # four days make a rough emulator; the wiring is under test here
    )
    summary = json.loads(line.strip().splitlines()[-1])
    out = _invoke(
        "evaluate",
        "--data",
        str(d / "data"),
        "--emulator",
        str(d / "em"),
        "--runs",
        str(d / "runs"),
        "--out",
        str(d / "report"),
        "--station",
        str(st),
        "--no-mpc",
    )
    doc = json.loads((d / "report" / "evaluation.json").read_text())
    return d, load_station(st), summary, doc, out


def test_train_records_the_objective_and_the_time_features(chain):
    d, station, summary, _, _ = chain
    assert summary["objective"] == "cost"
    assert summary["time_features"] == [
        "tod_sin",
        "tod_cos",
        *(f"price_k{k}" for k in range(PRICE_STEPS + 1)),
    ]
    policy = d / "runs" / "none" / "policy"
    reward = json.loads((policy / "reward.json").read_text())
    assert reward["weights"]["objective"] == "cost" and reward["price_ref_per_kwh"] > 0
    names = json.loads((policy / "policy.json").read_text())["obs_names"]
    assert names[-(PRICE_STEPS + 3) :] == summary["time_features"]


def test_the_loaded_policy_reads_the_tariff_as_published(chain):
    """Given fewer prices than it reads (or none), the controller takes them from the tariff."""
    d, station, *_ = chain
    ctl = load_policy_controller(d / "runs" / "none", station)
    layout = ObsLayout.for_names(
        station, json.loads((d / "runs/none/policy/policy.json").read_text())["obs_names"]
    )
    cols = layout.slices["price"]
    t = pd.Timestamp("2024-01-15 06:56", tz="UTC")  # a Monday; the day rate starts at 07:00 Lisbon (UTC+0)
    base = dict(
        step=0,
        level_m=5.0,
        inflow_m3h=8000.0,
        online=np.ones(station.n_pumps, dtype=bool),
        power_kw=np.zeros(station.n_pumps),
        freq_hz=np.zeros(station.n_pumps),
        time_utc=t,
    )
    want = [_hand_price(t + pd.Timedelta(seconds=k * station.step_s)) for k in range(PRICE_STEPS + 1)]
    assert want == [0.08, 0.08, 0.16, 0.16]
    for given in (None, np.array([0.08]), np.array([*want, 0.5, 0.5])):
        x = ctl.encode(Observation(**base, price_per_kwh=given))
        np.testing.assert_allclose(x[cols], want)
    assert ctl.act(Observation(**base)).power_frac is not None


def test_evaluation_reports_money_for_every_scenario(chain):
    d, station, _, doc, out = chain
    money = doc["money"]
    assert money["currency"] == "EUR" and money["tariff"] and money["motor_limits"] and money["cleanout"]
    assert money["outflow_max_m3h"] == CAP_M3H
    assert money["agents_objective"] == {"ppo_none": "cost"}
    assert money["saving_captured_against"] == "constrained_optimum_cost"
    names = set(doc["scenarios"])
    assert {"optimum", "optimum_cost", "constrained_optimum", "constrained_optimum_cost", "ppo_none"} <= names
    assert set(money["scenarios"]) == names
    for name, sides in money["scenarios"].items():
        assert set(sides) == set(doc["scenarios"][name])
        for f in sides.values():
            assert set(f) == set(MONEY_FIGURES) | {"cost_vs_rules_pct", "saving_captured_constrained"}
            assert f["cost"] > 0 and f["cleanouts_done"] is not None and f["outflow_limit_steps"] is not None
    for name in doc["scenarios"]:  # the headline figures keep their own keys
        for f in doc["scenarios"][name].values():
            assert set(FIGURES) <= set(f)
            assert not set(MONEY_FIGURES) & set(f)
    m = money["scenarios"]
    for side in ("emulator", "plant"):
        # what a station could follow keeps every limit; the unconstrained bound does not
        for name in ("rules", "ppo_none", "constrained_optimum", "constrained_optimum_cost"):
            assert m[name][side]["limit_violations"] == 0, (name, side)
        assert m["optimum"][side]["limit_violations"] > 0
        rules, ref = m["rules"][side]["cost"], m["constrained_optimum_cost"][side]["cost"]
        for name, sides in m.items():
            if side not in sides:
                continue
            f = sides[side]
            assert f["cost_vs_rules_pct"] == pytest.approx(100 * (rules - f["cost"]) / rules), name
            if rules > ref:  # (rules − this) / (rules − constrained optimum), on cost
                assert f["saving_captured_constrained"] == pytest.approx((rules - f["cost"]) / (rules - ref))
            else:  # the rules were cheaper (here by letting the well rise into the alarm): no gap to close
                assert f["saving_captured_constrained"] is None
    page = (d / "report" / "index.html").read_text()
    assert "Money and motors" in page and "limit violations" in page and "cost [EUR]" in page
    assert "money and motors, on the plant" in out


def test_cost_is_the_energy_priced_by_hand(chain):
    """The recorded history's cost: its power over each step at the hand-reckoned tariff."""
    d, station, _, doc, _ = chain
    ep = pd.read_parquet(d / "data" / "episodes.parquet")
    ep = ep[ep["split"] == "test"].sort_values(["episode_id", "step"])
    cost = 0.0
    dt_h = station.step_s / 3600.0
    for _, e in ep.groupby("episode_id"):
        power = e[[station.pump_columns(i)[0] for i in range(station.n_pumps)]].to_numpy()[:-1].sum(axis=1)
        times = pd.DatetimeIndex(e["timestamp"])[:-1]
        cost += sum(p * dt_h * _hand_price(t) for p, t in zip(power, times, strict=True))
    assert doc["money"]["scenarios"]["history"]["plant"]["cost"] == pytest.approx(cost, rel=1e-9)


def test_a_station_without_money_keeps_its_report(chain):
    """No tariff, limits, clean-out or outflow limit: no money section, no money scenarios."""
    from wetwell.evaluate.report import has_money

    assert not has_money(load_station(default_station_path()))
    assert has_money(chain[1])


def test_the_service_runs_the_cost_agent_with_prices(chain, tmp_path):
    """The trained folder under the service on a real OPC UA server on loopback: the policy is in
    charge (no policy error), every step logs the prices it saw and a finite cost-weighted reward."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "service"))
    from service_helpers import make_server, rows

    from wetwell.service.runner import build_service
    from wetwell.service.tags import default_tagmap_path, load_tagmap

    d, station, *_ = chain
    tags = load_tagmap(default_tagmap_path(), station)
    tags = tags.model_copy(update={"stale_after_s": 8 * station.step_s})
    db = tmp_path / "log.sqlite"
    start = pd.Timestamp("2024-01-15 06:30", tz="UTC")

    async def main() -> None:
        async with make_server(station, tmp_path / "pki") as server:
            service = build_service(
                station=station,
                tags=tags,
                policy=str(d / "runs" / "none"),
                log=db,
                endpoint=server.endpoint,
                steps=30,
                speedup=2400.0,
                clock_start=start,
            )
            await service.run()

    asyncio.run(main())
    got = rows(db)
    assert len(got) == 30
    assert not any("policy_error" in r["reason"] for r in got)
    assert sum(1 for r in got if not r["fallback"]) > 10
    for r in got:
        state = json.loads(r["state_json"])
        t = pd.Timestamp(state["station_time"]).tz_convert(UTC)
        assert state["price_per_kwh"][0] == pytest.approx(_hand_price(t))
        assert r["reward"] is not None and np.isfinite(r["reward"])
