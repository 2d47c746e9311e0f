"""Fixtures of the ingest tests: the default station, variants of its SCADA map, small records.

The helpers are handed out as fixtures because the suite runs with ``--import-mode=importlib``
(test folders are not on ``sys.path``, so a helper module could not be imported).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml

from wetwell.config import Station, default_station_path, load_station, station_from_dict


def _station_with(scada: dict[str, Any] | None = None, **top: Any) -> Station:
    """The default station with its ``scada`` section (and any top-level section) replaced."""
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    if scada is not None:
        data["scada"] = {**data["scada"], **scada}
    data.update(top)
    return station_from_dict(data, "test station")


def _regular_records(
    station: Station, n: int, dt_s: float = 120.0, start: str = "2024-01-08T00:00:00Z", seed: int = 0
) -> pd.DataFrame:
    """A clean canonical record, one row every ``dt_s`` seconds, values that move like a sensor's."""
    rng = np.random.default_rng(seed)
    t = pd.Timestamp(start) + pd.to_timedelta(np.arange(n) * dt_s, unit="s")
    data: dict[str, Any] = {
        "timestamp": t,
        "level_m": 6.0 + 0.2 * np.sin(np.arange(n) / 30.0) + 0.01 * rng.standard_normal(n),
        "inflow_m3h": 7000.0 + 300.0 * rng.standard_normal(n),
        "outflow_m3h": 7000.0 + 300.0 * rng.standard_normal(n),
    }
    for i in range(station.n_pumps):
        power, freq, online = station.pump_columns(i)
        running = i < 2
        data[power] = (80.0 + 2.0 * rng.standard_normal(n)) if running else np.zeros(n)
        data[freq] = (45.0 + 0.5 * rng.standard_normal(n)) if running else np.zeros(n)
        data[online] = np.ones(n, dtype=np.int8)
    return pd.DataFrame(data)


def _write_csv(frame: pd.DataFrame, path: Path, **kwargs: Any) -> Path:
    frame.to_csv(path, index=False, **kwargs)
    return path


@pytest.fixture(scope="session")
def station() -> Station:
    return load_station(default_station_path())


@pytest.fixture(scope="session")
def station_with() -> Callable[..., Station]:
    return _station_with


@pytest.fixture(scope="session")
def regular_records() -> Callable[..., pd.DataFrame]:
    return _regular_records


@pytest.fixture(scope="session")
def write_csv() -> Callable[..., Path]:
    return _write_csv
