"""The service and dashboard tests' shared fixtures (their conftests import them)."""

from __future__ import annotations

from pathlib import Path

import pytest

from wetwell.config import Station
from wetwell.service.tags import TagMap, default_tagmap_path, load_tagmap


@pytest.fixture(scope="session")
def tagmap(station: Station) -> TagMap:
    """The shipped map, with staleness at 8 steps so a loaded 2-core machine does not trip it."""
    tm = load_tagmap(default_tagmap_path(), station)
    return tm.model_copy(update={"stale_after_s": 8 * station.step_s})


@pytest.fixture(scope="session")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One PKI folder for the session: certificates are generated once, then reused."""
    return tmp_path_factory.mktemp("pki")
