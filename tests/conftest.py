from __future__ import annotations

from pathlib import Path

import pytest

from wetwell.config import Station, load_station

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(REPO / "stations" / "default.yaml")
