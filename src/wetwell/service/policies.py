"""Loading the controller and the forecaster the service runs (one place for each).

``--policy rules`` is today's rule control; any other value is a policy folder (or the run
folder training saved it in), wrapped with the observation encoder of the environment that
trained it (``wetwell.emulator.env.load_policy_controller``). ``--forecaster DIR`` is a model
saved by ``wetwell forecast fit`` (``wetwell.forecast.forecaster.load_forecaster``).
"""

from __future__ import annotations

from pathlib import Path

from wetwell.config import Station
from wetwell.control.base import Controller
from wetwell.control.ppo.policy import ForecastSpec
from wetwell.errors import ConfigError, ModelError
from wetwell.service.forecasting import Forecaster

RULES = "rules"


def load_controller(spec: str, station: Station) -> Controller:
    """The controller named by ``--policy``: ``rules`` or a saved policy (its folder or run folder)."""
    if spec == RULES:
        from wetwell.control.rules import RuleController

        return RuleController()
    path = Path(spec)
    if not path.exists():
        raise ConfigError(
            f"--policy {spec}: no such file or folder; give a policy folder, its run folder, or 'rules'"
        )
    from wetwell.emulator.env import load_policy_controller

    return load_policy_controller(path, station)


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


def forecast_spec(controller: Controller) -> ForecastSpec | None:
    """The forecast rows a saved policy reads (its artifact's contract), None for other controllers."""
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
