"""Loading the controller and the forecaster the service runs (one place for each).

``--policy rules`` is today's rule control; any other value is a policy artifact (or the run
folder training saved it in) read by the PPO package's ``load_policy``. ``--forecaster DIR``
is a model saved by ``wetwell forecast fit`` read by the forecast package's
``load_forecaster``. Both imports are lazy, so the service runs with the rule control even
where those packages are not installed, and says so clearly when they are needed.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from wetwell.control.base import Controller
from wetwell.errors import ConfigError, ModelError
from wetwell.service.forecasting import Forecaster

RULES = "rules"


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


def load_controller(spec: str) -> Controller:
    """The controller named by ``--policy``: ``rules`` or a saved policy artifact/run folder."""
    if spec == RULES:
        from wetwell.control.rules import RuleController

        return RuleController()
    path = Path(spec)
    if not path.exists():
        raise ConfigError(
            f"--policy {spec}: no such file or folder; give a policy artifact, its run folder, or 'rules'"
        )
    load_policy = _loader("wetwell.control.ppo", "load_policy", f"--policy {spec}")
    policy = load_policy(path)
    if not callable(getattr(policy, "act", None)) or not callable(getattr(policy, "reset", None)):
        raise ModelError(f"--policy {spec}: the loaded object {type(policy).__name__} has no reset()/act()")
    return policy  # type: ignore[no-any-return]


def load_forecaster(model_dir: str | Path) -> Forecaster:
    """The intake forecaster saved in ``model_dir`` by ``wetwell forecast fit``."""
    path = Path(model_dir)
    if not path.exists():
        raise ConfigError(
            f"--forecaster {path}: no such folder; give the model folder `wetwell forecast fit` wrote"
        )
    loader = _loader("wetwell.forecast", "load_forecaster", f"--forecaster {path}")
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
    return False
