from __future__ import annotations

import os
from pathlib import Path

import pytest

from wetwell.config import Station, load_station

REPO = Path(__file__).resolve().parents[1]

# CLI output is read by the tests as text: a wide console (rich reads COLUMNS when not on a
# terminal) keeps long temp paths, longer still under pytest-xdist, from being wrapped mid-word.
os.environ.setdefault("COLUMNS", "250")


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(REPO / "stations" / "default.yaml")
