"""Shared test data: virtual-station intake and an ingest folder built by the contract."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wetwell.config import load_station
from wetwell.forecast.io import virtual_inflow, write_virtual_ingest

STATION = Path(__file__).resolve().parents[2] / "stations" / "default.yaml"


__all__ = ["intake", "write_virtual_ingest"]


def intake(days: float, step_s: float = 120.0, seed: int = 0, start: str = "2024-01-01") -> pd.Series:
    """Virtual intake [m³/h] with meter noise, default station."""
    model = load_station(STATION).virtual.intake
    return virtual_inflow(model, start, days, step_s, np.random.default_rng(seed))


@pytest.fixture(scope="session")
def series_40d() -> pd.Series:
    return intake(40, seed=3)
