"""Assembling a control service from its parts (the CLI, the tests and the benchmark use this)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from wetwell.config import Station
from wetwell.control.base import Controller
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetySupervisor
from wetwell.errors import ConfigError
from wetwell.reward import Reward, load_reward
from wetwell.service.forecasting import Forecaster, RollingForecast, forecast_selection
from wetwell.service.lock import open_writer_log
from wetwell.service.loop import ControlService, ServiceConfig
from wetwell.service.opcua_client import ScadaClient
from wetwell.service.policies import (
    MPC,
    RULES,
    forecast_spec,
    load_controller,
    load_forecaster,
    needs_forecasts,
)
from wetwell.service.security import ClientSecurity
from wetwell.service.tags import TagMap, load_tagmap
from wetwell.service.trust import with_pin


def build_service(
    *,
    station: Station,
    tags: Path | TagMap,
    policy: str | Controller,
    log: Path,
    endpoint: str,
    security: ClientSecurity | None = None,
    shadow: bool = False,
    steps: int | None = None,
    speedup: float = 1.0,
    forecaster: Path | Forecaster | None = None,
    watchdog_s: float = 10.0,
    timeout_s: float = 2.0,
    history: Path | None = None,
    clock_start: pd.Timestamp | None = None,
    connect_timeout_s: float | None = None,
    reward: Reward | None = None,
    emulator: Path | None = None,
) -> ControlService:
    """A ready-to-run service; every configuration error is raised here, before connecting.

    ``policy`` is ``"rules"``, ``"mpc"`` (planning on ``emulator``), a policy folder, or a
    Controller object (tests, benchmarks);
    the fallback is always a fresh :class:`RuleController`. A policy that records the
    forecast rows it was trained on (:class:`~wetwell.control.ppo.policy.ForecastSpec`) gets
    exactly those rows from the forecaster, or the service is refused here, naming both.
    ``history`` (an export) and the log itself fill the forecast window
    (:meth:`ControlService.prepare`); ``clock_start`` sets the station time of the first step.
    The logged reward is the one the policy was trained with (its ``reward.json``), ``reward``
    for a Controller object, the paper's for the rules.
    """
    tagmap = tags if isinstance(tags, TagMap) else load_tagmap(tags, station)
    tagmap.check_against(station)
    if isinstance(policy, str):
        name = policy
        controller = load_controller(policy, station, emulator, tagmap.safety)
        if reward is None and policy not in (RULES, MPC):
            reward = load_reward(policy, station)
    else:
        name, controller = type(policy).__name__, policy
    fallback: Controller = controller if name == RULES else RuleController()
    if "freq_hz" not in tagmap.kinds(station.n_pumps):
        raise ConfigError(
            "tag map: setpoints lack pumpN_freq_hz for some pump; the rule control (the fallback) "
            "sends frequency set-points, so every pump needs one"
        )
    fc_model = load_forecaster(forecaster) if isinstance(forecaster, str | Path) else forecaster
    needs = needs_forecasts(controller)
    if needs and fc_model is None:
        raise ConfigError(
            f"--policy {name} uses intake forecasts; give --forecaster MODEL_DIR (the folder `wetwell forecast fit` wrote)"
        )
    spec = forecast_spec(controller, fc_model)
    where = f"--forecaster {forecaster}" if isinstance(forecaster, str | Path) else "the forecaster"
    selection = (
        forecast_selection(spec, fc_model, where) if spec is not None and fc_model is not None else None
    )
    rolling = RollingForecast(fc_model, selection) if fc_model is not None else None
    supervisor = SafetySupervisor(controller, fallback, tagmap.safety)
    client = ScadaClient(endpoint, tagmap, with_pin(security or ClientSecurity(), log), timeout_s=timeout_s)
    config = ServiceConfig(
        endpoint,
        name,
        shadow=shadow,
        steps=steps,
        speedup=speedup,
        watchdog_s=watchdog_s,
        clock_start=clock_start,
        connect_timeout_s=connect_timeout_s,
    )
    tlog = open_writer_log(log, endpoint, shadow)  # one writer: a second service stops here
    client.on_event = tlog.event
    service = ControlService(
        station,
        tagmap,
        client,
        supervisor,
        tlog,
        config,
        forecast=rolling,
        needs_forecasts=needs,
        reward=reward,
    )
    service.prepare(history)
    return service
