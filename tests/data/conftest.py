"""Fixtures of the ingest tests; helpers live in ``data_helpers.py``."""

from __future__ import annotations

import pytest

from wetwell.config import Station, default_station_path, load_station


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(default_station_path())
