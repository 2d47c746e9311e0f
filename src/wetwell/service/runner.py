"""Assembling a control service from its parts (the CLI, the tests and the benchmark use this)."""

from __future__ import annotations

from pathlib import Path

from wetwell.config import Station
from wetwell.control.base import Controller
from wetwell.control.rules import RuleController
from wetwell.control.safety import SafetySupervisor
from wetwell.errors import ConfigError
from wetwell.service.forecasting import Forecaster, RollingForecast
from wetwell.service.lock import open_writer_log
from wetwell.service.loop import ControlService, ServiceConfig
from wetwell.service.opcua_client import ScadaClient
from wetwell.service.policies import RULES, load_controller, load_forecaster, needs_forecasts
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
    connect_timeout_s: float | None = None,
) -> ControlService:
    """A ready-to-run service; every configuration error is raised here, before connecting.

    ``policy`` is ``"rules"``, a policy folder, or a Controller object (tests, benchmarks);
    the fallback is always a fresh :class:`RuleController`.
    """
    tagmap = tags if isinstance(tags, TagMap) else load_tagmap(tags, station)
    tagmap.check_against(station)
    if isinstance(policy, str):
        name = policy
        controller = load_controller(policy, station)
    else:
        name, controller = type(policy).__name__, policy
    fallback: Controller = controller if name == RULES else RuleController()
    if "freq_hz" not in tagmap.kinds(station.n_pumps):
        raise ConfigError(
            "tag map: setpoints lack pumpN_freq_hz for some pump; the rule control (the fallback) "
            "sends frequency set-points, so every pump needs one"
        )
    fc_model = load_forecaster(forecaster) if isinstance(forecaster, str | Path) else forecaster
    rolling = RollingForecast(fc_model) if fc_model is not None else None
    needs = needs_forecasts(controller)
    if needs and rolling is None:
        raise ConfigError(
            f"--policy {name} uses intake forecasts; give --forecaster MODEL_DIR (the folder `wetwell forecast fit` wrote)"
        )
    supervisor = SafetySupervisor(controller, fallback, tagmap.safety)
    client = ScadaClient(endpoint, tagmap, with_pin(security or ClientSecurity(), log), timeout_s=timeout_s)
    config = ServiceConfig(
        endpoint,
        name,
        shadow=shadow,
        steps=steps,
        speedup=speedup,
        watchdog_s=watchdog_s,
        connect_timeout_s=connect_timeout_s,
    )
    tlog = open_writer_log(log, endpoint, shadow)  # one writer: a second service stops here
    client.on_event = tlog.event
    return ControlService(
        station,
        tagmap,
        client,
        supervisor,
        tlog,
        config,
        forecast=rolling,
        needs_forecasts=needs,
    )
