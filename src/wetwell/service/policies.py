"""Loading the controller and the forecaster the service runs (one place for each).

``--policy rules`` is today's rule control; any other value is a policy folder (or the run
folder training saved it in) read by the PPO package (``wetwell.control.ppo.policy``). ``--forecaster DIR``
is a model saved by ``wetwell forecast fit`` read by the forecast package's
``load_forecaster``. Both imports are lazy, so the service runs with the rule control even
where those packages are not installed, and says so clearly when they are needed.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from wetwell.config import Station
from wetwell.control.base import Controller
from wetwell.errors import ConfigError, ModelError
from wetwell.service.forecasting import Forecaster

RULES = "rules"


def _optional(module: str, name: str) -> Any:
    try:
        return getattr(importlib.import_module(module), name, None)
    except ImportError:
        return None


def _loader(module: str, name: str, what: str) -> Any:
    try:
        mod = importlib.import_module(module)
    except ImportError as err:
        raise ModelError(
            f"{what} needs {module}, which cannot be imported ({err}); use --policy rules"
        ) from None
    fn = getattr(mod, name, None)
    if fn is None:
        raise ModelError(
            f"{what} needs {module}.{name}, which this version does not provide; use --policy rules"
        )
    return fn


def load_controller(spec: str, station: Station | None = None) -> Controller:
    """The controller named by ``--policy``: ``rules`` or a saved policy folder.

    A policy folder goes through the PPO package's ``load_controller(path, station)`` (a
    Controller over the saved artifact, with the observation encoder of the environment that
    trained it); where that hook is missing, ``load_policy(path, station)`` must itself return
    a Controller.
    """
    if spec == RULES:
        from wetwell.control.rules import RuleController

        return RuleController()
    path = Path(spec)
    if not path.exists():
        raise ConfigError(
            f"--policy {spec}: no such file or folder; give a policy folder, its run folder, or 'rules'"
        )
    if (path / "policy").is_dir():  # the run folder training saved
        path = path / "policy"
    loader = _optional("wetwell.control.ppo.policy", "load_controller")
    if loader is None:
        loader = _loader("wetwell.control.ppo.policy", "load_policy", f"--policy {spec}")
    policy = loader(path, station)
    if not callable(getattr(policy, "reset", None)) or not callable(getattr(policy, "act", None)):
        raise ModelError(
            f"--policy {spec}: {type(policy).__name__} is a bare network without reset()/act(Observation); "
            f"this version of wetwell.control.ppo lacks load_controller(path, station) to wrap it "
            f"with its observation encoder; use --policy rules"
        )
    return policy  # type: ignore[no-any-return]


def load_forecaster(model_dir: str | Path) -> Forecaster:
    """The intake forecaster saved in ``model_dir`` by ``wetwell forecast fit``."""
    path = Path(model_dir)
    if not path.exists():
        raise ConfigError(
            f"--forecaster {path}: no such folder; give the model folder `wetwell forecast fit` wrote"
        )
    loader = _loader("wetwell.forecast.forecaster", "load_forecaster", f"--forecaster {path}")
    model = loader(path)
    if not isinstance(model, Forecaster):
        raise ModelError(
            f"--forecaster {path}: {type(model).__name__} lacks history_steps / predict_one(history_m3h, issue_time)"
        )
    return model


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
