from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
sys.path.insert(0, str(Path(__file__).parents[1] / "service"))

from wetwell.config import Station, default_station_path, load_station  # noqa: E402
from wetwell.service.tags import TagMap, default_tagmap_path, load_tagmap  # noqa: E402


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(default_station_path())


@pytest.fixture(scope="session")
def tagmap(station: Station) -> TagMap:
    """The shipped map, with staleness at 8 steps so a loaded 2-core machine does not trip it."""
    tm = load_tagmap(default_tagmap_path(), station)
    return tm.model_copy(update={"stale_after_s": 8 * station.step_s})


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("pki")
