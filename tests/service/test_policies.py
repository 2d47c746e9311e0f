"""Policy and forecaster loading, and the start-up refusals that go with them."""

from __future__ import annotations

from pathlib import Path

import pytest

from wetwell.config import Station
from wetwell.control.base import Observation, PumpCommand
from wetwell.control.rules import RuleController
from wetwell.errors import ConfigError, ModelError
from wetwell.service.policies import load_controller, load_forecaster, needs_forecasts
from wetwell.service.runner import build_service
from wetwell.service.tags import TagMap


class NeedsForecasts:
    needs_forecasts = True

    def reset(self, station: Station) -> None: ...

    def act(self, obs: Observation) -> PumpCommand:
        raise NotImplementedError


def test_rules_and_bad_paths(station: Station, tmp_path: Path) -> None:
    assert isinstance(load_controller("rules", station), RuleController)
    with pytest.raises(ConfigError, match="no such file or folder"):
        load_controller(str(tmp_path / "nope"), station)
    with pytest.raises(ModelError, match="not a policy folder"):
        load_controller(str(tmp_path), station)  # exists, but holds no policy
    with pytest.raises(ConfigError, match="no such folder"):
        load_forecaster(tmp_path / "nope")


def test_forecast_policy_without_forecaster_is_refused(
    station: Station, tagmap: TagMap, tmp_path: Path
) -> None:
    assert needs_forecasts(NeedsForecasts()) and not needs_forecasts(RuleController())
    with pytest.raises(ConfigError, match="--forecaster MODEL_DIR"):
        build_service(
            station=station,
            tags=tagmap,
            policy=NeedsForecasts(),
            log=tmp_path / "l.sqlite",
            endpoint="opc.tcp://127.0.0.1:1",
        )
    assert not (tmp_path / "l.sqlite").exists(), "refused before anything was opened"


def test_map_without_frequency_set_points_is_refused(
    station: Station, tagmap: TagMap, tmp_path: Path
) -> None:
    only_power = {k: v for k, v in tagmap.setpoints.items() if k.endswith("power_frac")}
    with pytest.raises(ConfigError, match="pumpN_freq_hz"):
        build_service(
            station=station,
            tags=tagmap.model_copy(update={"setpoints": only_power}),
            policy="rules",
            log=tmp_path / "l.sqlite",
            endpoint="opc.tcp://127.0.0.1:1",
        )
