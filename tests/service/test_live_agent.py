"""The trained agent runs the station: real server, real service, a trained policy, its real forecaster.

Everything is real at small sizes: 14 simulated days of the test station under today's
rules → ingest → the GBT fit of ``forecast fit`` (7 quantiles) and its episode forecasts → emulator fit → a
short PPO run of the probabilistic agent (which reads q25/q50/q75 only). Then the next,
calm day is served by a virtual station behind OPC UA, and the service runs the policy with
the forecaster, its rolling window filled from the history export. Checked: the policy is
in charge on ≥ 95 % of the day's steps, every takeover carries a named reason, and a
restarted service (same log, no export: the day it logged fills the window) has the policy
in charge again within 2 steps.
"""

from __future__ import annotations

import asyncio
import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from service_helpers import free_port, rows

from wetwell.config import Station, default_station_path, station_from_dict
from wetwell.control.ppo.policy import load_policy
from wetwell.control.ppo.train import PPOConfig, train
from wetwell.control.rules import RuleController
from wetwell.data.ingest import ingest
from wetwell.emulator.env import make_batched_env
from wetwell.emulator.fit import fit_emulator
from wetwell.errors import ConfigError
from wetwell.forecast import features as ft
from wetwell.forecast import io as fio
from wetwell.forecast.episodes import STATE_QUANTILES, episode_forecasts, out_of_sample_rows, training_rows
from wetwell.forecast.forecaster import DEFAULT_QUANTILES, Forecaster, load_forecaster
from wetwell.forecast.models import GBT_DEFAULTS
from wetwell.service.loop import ControlService
from wetwell.service.opcua_server import PlantServer
from wetwell.service.runner import build_service
from wetwell.service.security import ServerSecurity
from wetwell.service.tags import TagMap
from wetwell.station.intake import generate_intake
from wetwell.station.plant import VirtualStation
from wetwell.station.simulate import simulate_history, write_history

DAYS = 14
HORIZON = 10
RESTART_STEPS = 10
SPEEDUP = 2400.0  # 120 s steps → 50 ms of wall time per step
TRAIN = dict(
    iterations=400,
    timesteps_per_update=400,
    gae_horizon=HORIZON,
    minibatch_size=200,
    epochs=4,
    eval_every=400,
    learning_rate=1e-3,
)


@dataclass(frozen=True)
class Artifacts:
    station: Station
    history: Path
    forecaster: Path
    policy: Path
    emulator: Path
    day_start: pd.Timestamp
    day_inflow_m3h: np.ndarray


def _station() -> Station:
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["scada"]["gap_tolerance_s"] = 1200  # bridge the recorder's 20-min intervals
    return station_from_dict(data, "test station")


def _forecast_fit(data_dir: Path, model_dir: Path) -> None:
    """What ``wetwell forecast fit`` does for its GBT model, at a small size.

    The same calls as :func:`wetwell.forecast.pipeline.fit_suite` — the out-of-sample rows,
    the purged training rows, the 7-quantile fit saved where ``load_forecaster`` finds it,
    and the episode forecasts (q25/q50/q75, test episodes from that saved model, training
    episodes out of fold) — without the three benchmark models (the linear quantile fit alone
    takes minutes on a loaded 2-core machine).
    """
    series, _ = ft.uniform_series(fio.load_grid_inflow(data_dir)[0])
    eps = fio.load_episodes(data_dir)
    test, _ = out_of_sample_rows(pd.DatetimeIndex(series.index), eps)
    train_rows = training_rows(test, HORIZON, ft.history_steps(ft.uniform_series(series)[1], 8))
    opts = dict(horizon=HORIZON, n_lags=8, params=dict(GBT_DEFAULTS), seed=0, max_rows=4000)
    model = Forecaster("gbt", quantiles=DEFAULT_QUANTILES, **opts).fit(series, train_rows)  # type: ignore[arg-type]
    model.save(model_dir / "gbt")
    frame, _ = episode_forecasts(
        series,
        eps,
        lambda: Forecaster("gbt", quantiles=STATE_QUANTILES, **opts),  # type: ignore[arg-type]
        test,
        n_folds=2,
        test_model=model,
    )
    frame.to_parquet(data_dir / fio.FORECASTS, index=False)


@pytest.fixture(scope="module")
def artifacts(tmp_path_factory: pytest.TempPathFactory) -> Artifacts:
    st = _station()
    root = tmp_path_factory.mktemp("live")
    start = pd.Timestamp("2024-03-01", tz="UTC")
    sim = simulate_history(st, days=DAYS, seed=11, start=start)
    write_history(sim, root / "history.parquet")
    ingest(root / "history.parquet", st, root / "data")
    _forecast_fit(root / "data", root / "forecast")
    fit_emulator(root / "data", st, root / "emulator", checks=False, drift=False)
    cfg = PPOConfig(**TRAIN)  # type: ignore[arg-type]
    env = make_batched_env(
        data_dir=root / "data",
        emulator_dir=root / "emulator",
        forecasts="probabilistic",
        n_envs=cfg.n_envs,
        station=st,
        horizon=HORIZON,
    )
    train(env, None, cfg, root / "run", progress=False)
    # The calm day after the record: the intake the served station will see.
    day_start = start + pd.Timedelta(days=DAYS)
    n = int(86400 / st.step_s) + RESTART_STEPS
    q = generate_intake(st.virtual.intake, day_start, n, st.step_s, np.random.default_rng(12))
    return Artifacts(
        st,
        root / "history.parquet",
        root / "forecast",
        root / "run",
        root / "emulator",
        day_start,
        q["inflow_m3h"].to_numpy(),
    )


def _server(art: Artifacts, pki: Path, level_m: float) -> PlantServer:
    return PlantServer(
        art.station,
        VirtualStation(art.station),
        f"opc.tcp://127.0.0.1:{free_port()}",
        ServerSecurity(pki, {}, True, None),
        speedup=SPEEDUP,
        rng=np.random.default_rng(0),
        local_controller=RuleController(),
        start_time=art.day_start,
        initial_level_m=level_m,
        inflow_m3h=art.day_inflow_m3h,
    )


async def _lockstep(server: PlantServer, service: ControlService) -> None:
    """Run ``service`` with the served station one step ahead of it, step for step.

    The station advances (and publishes) as the last act of each service step, instead of on
    its own clock: on a loaded 2-core machine a stall of one wall second is 20 station steps at
    ×2400, which would test the machine's load rather than the policy. The OPC UA reads,
    writes, validation and timestamps are the real ones, so two rules keep them true:

    - the publish is part of the step, so the next read sees the new state. A test task
      polling ``steps_done`` can lose the race to that read, which then sees the state of a
      step before, aged by the policy's compute time × 2400: over 0.15 s of MPC replanning is
      a "stale" level (360 s);
    - two publishes are at least one step of wall time (``step_s / speedup``) apart. The
      readings' source times are wall times × speedup, and a service catching up after a slow
      step would otherwise read steps a few ms apart: 120 s of level change in a few seconds,
      an implausible rate.

    Either way the validator holds the last valid level and the supervisor acts on it: a CI
    run of the MPC test held 7.05 m with every pump on (before these rules).
    """
    one_step = service._step
    loop = asyncio.get_running_loop()
    period_s = server.station.step_s / SPEEDUP
    last_publish = loop.time()

    async def step_then_station(step: int) -> None:
        nonlocal last_publish
        await one_step(step)
        wait_s = last_publish + period_s - loop.time()
        if wait_s > 0:
            await asyncio.sleep(wait_s)
        server.advance()
        await server._publish()  # the server's own publishing of the new state
        last_publish = loop.time()

    service._step = step_then_station  # type: ignore[method-assign]
    try:
        await service.run()
    finally:
        service._step = one_step  # type: ignore[method-assign]


def test_the_policy_artifact_states_its_forecast_rows(artifacts: Artifacts) -> None:
    """The policy reads q25/q50/q75 × HORIZON; the forecaster issues 7 quantiles × HORIZON."""
    doc = json.loads((artifacts.policy / "policy" / "policy.json").read_text())
    assert doc["forecast"] == {
        "kind": "quantiles",
        "quantiles": [0.25, 0.5, 0.75],
        "horizon": HORIZON,
        "step_s": artifacts.station.step_s,
    }
    fc = load_forecaster(artifacts.forecaster)
    assert len(fc.quantiles) == 7 and fc.leads == list(range(1, HORIZON + 1))


def test_a_forecaster_that_cannot_serve_the_policy_is_refused_before_connecting(
    artifacts: Artifacts, tagmap: TagMap, tmp_path: Path
) -> None:
    fc = load_forecaster(artifacts.forecaster)
    fc.quantiles = tuple(q for q in fc.quantiles if q != 0.25)  # a forecaster without q25
    with pytest.raises(ConfigError) as err:
        build_service(
            station=artifacts.station,
            tags=tagmap,
            policy=str(artifacts.policy),
            log=tmp_path / "log.sqlite",
            endpoint="opc.tcp://127.0.0.1:9",  # nothing listens: the refusal comes first
            forecaster=fc,
        )
    msg = str(err.value)
    assert "q25 is missing" in msg and "the policy reads quantiles q25/q50/q75" in msg
    assert not (tmp_path / "log.sqlite").exists() or not rows(tmp_path / "log.sqlite")


def test_policy_in_charge_of_a_calm_day_and_after_a_restart(
    artifacts: Artifacts, tagmap: TagMap, pki: Path, tmp_path: Path
) -> None:
    art = artifacts
    n_day = int(86400 / art.station.step_s)
    restart_steps = RESTART_STEPS
    assert art.day_inflow_m3h.max() < 0.9 * art.station.virtual.intake.max_m3h, "a calm day"
    db = tmp_path / "log.sqlite"

    server = _server(art, pki, art.station.levels.setpoint_m)
    common = dict(station=art.station, tags=tagmap, log=db, endpoint=server.endpoint, speedup=SPEEDUP)
    # Built before the server starts, so the station does not run ahead while the export is read.
    first = build_service(
        **common,  # type: ignore[arg-type]
        policy=str(art.policy),
        forecaster=art.forecaster,
        steps=n_day,
        history=art.history,
    )
    # The restart reuses the loaded policy and forecaster, so it takes milliseconds of wall
    # time (at ×SPEEDUP each wall second is 20 station steps the window would miss).
    policy, forecaster = first.supervisor.primary, first.forecast.forecaster  # type: ignore[union-attr]

    async def main() -> tuple[str, str]:
        await server.start_endpoint()
        await first.client.connect(check_nodes=True)
        try:
            await _lockstep(server, first)
            second = build_service(**common, policy=policy, forecaster=forecaster, steps=restart_steps)  # type: ignore[arg-type]
            await _lockstep(server, second)
        finally:
            await server.stop()
        return first.history_note, second.history_note

    note1, note2 = asyncio.run(main())
    # Where the window came from, and how full it was.
    fc = load_forecaster(art.forecaster)
    need = fc.history_steps
    assert note1.startswith(f"{need}/{need} steps of intake history from history file"), note1
    assert note2.startswith(f"{need}/{need} steps of intake history from transition log"), note2

    got = rows(db)
    assert [r["step"] for r in got] == list(range(n_day + restart_steps))
    day = got[:n_day]
    in_charge = [not r["fallback"] for r in day]
    share = sum(in_charge) / len(day)
    takeovers = Counter(r["reason"].split(":")[0] for r in day if r["fallback"])
    assert share >= 0.95, f"policy in charge on {share:.1%} of the day; takeovers {takeovers}"
    assert all(r["reason"] for r in day if r["fallback"]), "every takeover has a named reason"
    assert not any("forecast_unavailable" in r["reason"] or "policy_error" in r["reason"] for r in day)
    # The policy's observation had the 3 selected rows of the forecaster's 7.
    state = json.loads(day[5]["state_json"])
    assert np.shape(state["forecast_m3h"]) == (3, HORIZON)
    # The restart: the policy is back in charge within 2 steps.
    after = got[n_day:]
    first_policy = next(k for k, r in enumerate(after) if not r["fallback"])
    assert first_policy <= 2, [r["reason"] for r in after[:4]]
    policy = load_policy(art.policy / "policy")
    assert policy.meta.forecast is not None and policy.meta.forecast.quantiles == (0.25, 0.5, 0.75)


@pytest.mark.parametrize("look_ahead", ["off", "command"])
def test_mpc_runs_the_station_through_the_service(
    artifacts: Artifacts, tagmap: TagMap, pki: Path, tmp_path: Path, look_ahead: str
) -> None:
    """``--policy mpc --emulator DIR``: MPC plans on the fitted emulator with the forecaster's quartiles.

    MPC fills the tank fast and pumps it down in time; the high guard's look-ahead on the command
    about to be sent leaves it in charge as the level-alone guard does (the look-ahead on the last
    rise took it over on 20 % of these steps, all of them ``level_guard``).
    """
    art = artifacts
    tagmap = tagmap.model_copy(
        update={"safety": tagmap.safety.model_copy(update={"guard_look_ahead": look_ahead})}
    )
    steps = 120
    db = tmp_path / "mpc.sqlite"
    server = _server(art, pki, art.station.levels.setpoint_m)
    with pytest.raises(ConfigError, match="--emulator DIR"):
        build_service(station=art.station, tags=tagmap, policy="mpc", log=db, endpoint=server.endpoint)
    service = build_service(
        station=art.station,
        tags=tagmap,
        policy="mpc",
        emulator=art.emulator,
        forecaster=art.forecaster,
        log=db,
        endpoint=server.endpoint,
        speedup=SPEEDUP,
        steps=steps,
        history=art.history,
    )

    async def main() -> None:
        await server.start_endpoint()
        try:
            await _lockstep(server, service)
        finally:
            await server.stop()

    asyncio.run(main())
    got = rows(db)
    assert len(got) == steps
    share = sum(not r["fallback"] for r in got) / steps
    print("SHARE", share, Counter(r["reason"] for r in got if r["fallback"]))
    assert share >= 0.95, Counter(r["reason"] for r in got if r["fallback"])
    state = json.loads(got[5]["state_json"])
    assert np.shape(state["forecast_m3h"]) == (3, HORIZON)  # q25/q50/q75 of the forecaster's 7
    levels = np.array([r["level_m"] for r in got])
    lv = art.station.levels
    assert levels.max() < lv.alarm_m and levels.min() > lv.band_low_m
    assert all(json.loads(r["written_json"])["kind"] == "power_frac" for r in got if not r["fallback"])


def test_service_forecasts_equal_the_evaluations_at_the_same_issue_times(artifacts: Artifacts) -> None:
    """One path for forecasts: the service's rolling window + row selection reproduces the
    q25/q50/q75 the evaluation reads from ``forecasts.parquet`` for the test episodes (the
    same saved GBT model issued them), at issue times whose window holds no gap."""
    from wetwell.forecast import io
    from wetwell.forecast.episodes import fc_columns
    from wetwell.service.forecasting import RollingForecast, forecast_selection

    data_dir = artifacts.history.parent / "data"
    raw, _ = io.load_grid_inflow(data_dir)
    grid = raw.to_numpy(dtype=float)
    index = pd.DatetimeIndex(raw.index)
    eps = pd.read_parquet(data_dir / "episodes.parquet")
    frame = pd.read_parquet(data_dir / io.FORECASTS).merge(eps[["episode_id", "step", "timestamp", "split"]])
    test = frame[frame["split"] == "test"]
    fc = load_forecaster(artifacts.forecaster)
    spec = load_policy(artifacts.policy / "policy").meta.forecast
    assert spec is not None
    rolling = RollingForecast(fc, forecast_selection(spec, fc))
    need = fc.history_steps
    cols = fc_columns((0.25, 0.5, 0.75), HORIZON)
    pos = index.get_indexer(pd.DatetimeIndex(test["timestamp"]))
    complete = [
        k for k, p in enumerate(pos) if p >= need - 1 and np.isfinite(grid[p - need + 1 : p + 1]).all()
    ]
    assert len(complete) > 100
    picks = np.random.default_rng(0).choice(complete, size=40, replace=False)
    for k in picks:
        p = pos[k]
        rolling.prefill(grid[p - need + 1 : p + 1])
        live = rolling.forecast(index[p])
        assert live is not None, rolling.reason
        offline = test.iloc[k][cols].to_numpy(dtype=float).reshape(3, HORIZON)
        np.testing.assert_allclose(live, offline, rtol=1e-6, atol=1e-6)
