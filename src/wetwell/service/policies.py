"""Loading the controller and the forecaster the service runs (one place for each).

``--policy rules`` is today's rule control; ``--policy mpc`` is model-predictive control
planning on a fitted emulator (``--emulator DIR``); any other value is a policy folder (or the
run folder training saved it in), wrapped with the observation encoder of the environment that
trained it (``wetwell.control.ppo.policy.load_policy_controller``). ``--forecaster DIR`` is a model
saved by ``wetwell forecast fit`` (``wetwell.forecast.forecaster.load_forecaster``).
"""

from __future__ import annotations

from pathlib import Path

from wetwell.config import Station
from wetwell.control.base import Controller
from wetwell.control.ppo.policy import ForecastSpec
from wetwell.control.safety import SafetyLimits
from wetwell.errors import ConfigError, ModelError
from wetwell.service.forecasting import Forecaster

RULES = "rules"
MPC = "mpc"
#: The forecast rows MPC reads from the forecaster: the quartiles (its ``upper`` plans on q75).
MPC_QUANTILES = (0.25, 0.5, 0.75)


def load_controller(
    spec: str, station: Station, emulator: str | Path | None = None, limits: SafetyLimits | None = None
) -> Controller:
    """The controller named by ``--policy``: ``rules``, ``mpc`` (on ``emulator``, planning under
    the supervisor's ``limits``) or a saved policy."""
    if spec == RULES:
        from wetwell.control.rules import RuleController

        return RuleController()
    if spec == MPC:
        return load_mpc(station, emulator, limits or SafetyLimits())
    path = Path(spec)
    if not path.exists():
        raise ConfigError(
            f"--policy {spec}: no such file or folder; give a policy folder, its run folder, or 'rules'"
        )
    from wetwell.control.ppo.policy import load_policy_controller

    return load_policy_controller(path, station)


def load_mpc(
    station: Station, emulator: str | Path | None, limits: SafetyLimits, uncertainty: str = "upper"
) -> Controller:
    """MPC planning on the emulator in ``emulator`` (fitted for ``station``'s pumps), its ceiling
    below the supervisor's high-level guard of ``limits``."""
    if emulator is None:
        raise ConfigError(
            "--policy mpc plans on a model of the station: give --emulator DIR (the folder `wetwell emulator fit` wrote)"
        )
    path = Path(emulator)
    if not path.is_dir():
        raise ConfigError(f"--emulator {path}: no such folder; give the folder `wetwell emulator fit` wrote")
    from wetwell.control.mpc import UNCERTAINTIES, ModelPredictiveController, supervised_margin_m
    from wetwell.emulator.model import load_emulator
    from wetwell.emulator.plant import EmulatorStepModel

    model = load_emulator(path)
    if model.station.n_pumps != station.n_pumps or model.station.step_s != station.step_s:
        raise ConfigError(
            f"--emulator {path}: fitted for {model.station.n_pumps} pumps at {model.station.step_s:g} s, "
            f"the station file has {station.n_pumps} pumps at {station.step_s:g} s; fit it on this station's record"
        )
    if uncertainty not in UNCERTAINTIES:
        raise ConfigError(f"MPC uncertainty {uncertainty!r}: give one of {', '.join(UNCERTAINTIES)}")
    return ModelPredictiveController(
        EmulatorStepModel(model),
        uncertainty=uncertainty,  # type: ignore[arg-type]
        alarm_margin_m=supervised_margin_m(station, limits),
        limits_station=station,  # plan under the station file's motor limits
    )


def load_forecaster(model_dir: str | Path) -> Forecaster:
    """The intake forecaster saved in ``model_dir`` by ``wetwell forecast fit``."""
    path = Path(model_dir)
    if not path.exists():
        raise ConfigError(
            f"--forecaster {path}: no such folder; give the model folder `wetwell forecast fit` wrote"
        )
    from wetwell.forecast.forecaster import load_forecaster as load_model

    model = load_model(path)
    if not isinstance(model, Forecaster):
        raise ModelError(
            f"--forecaster {path}: {type(model).__name__} lacks history_steps / predict_one(history_m3h, issue_time)"
        )
    return model


def forecast_spec(controller: Controller, forecaster: object | None = None) -> ForecastSpec | None:
    """The forecast rows a controller reads: a saved policy's artifact contract; for MPC the
    quartiles over ``forecaster``'s whole horizon; None for other controllers."""
    from wetwell.control.mpc import ModelPredictiveController

    if isinstance(controller, ModelPredictiveController):
        leads = getattr(forecaster, "leads", None)
        if forecaster is None or not leads:
            return None
        return ForecastSpec("quantiles", MPC_QUANTILES, len(leads), controller.station.step_s)
    meta = getattr(getattr(controller, "policy", None), "meta", None)
    spec = getattr(meta, "forecast", None)
    return spec if isinstance(spec, ForecastSpec) else None


def needs_forecasts(controller: Controller) -> bool:
    """Whether the controller's state includes intake forecasts (DIGEST §6, 60 numbers).

    Policies say so with a ``needs_forecasts`` or ``uses_forecasts`` attribute; the rule
    control and controllers without the attribute do not need them.
    """
    for attr in ("needs_forecasts", "uses_forecasts"):
        value = getattr(controller, attr, None)
        if value is not None:
            return bool(value)
    # A saved PPO policy lists its inputs; forecast inputs are named fc_q25_k1, ... (the
    # forecast contract of docs/architecture.md).
    meta = getattr(getattr(controller, "policy", None), "meta", None)
    names = getattr(meta, "obs_names", ())
    return any(str(n).startswith("fc_") for n in names)
