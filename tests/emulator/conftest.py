"""Fixtures: 40 simulated days of the virtual station, ingested and fitted once per session.

The recorder's longest ordinary interval is 20 min (virtual.recorder.long_interval_min), so
the ingest bridges gaps up to 20 min (scada.gap_tolerance_s = 1200 s) to get episodes of the
paper's length; the outages still split them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from wetwell.config import Station, default_station_path, station_from_dict
from wetwell.data.ingest import ingest
from wetwell.emulator.fit import FitResult, fit_emulator
from wetwell.station.simulate import SimulationResult, simulate_history, write_history


@dataclass(frozen=True)
class Fitted:
    station: Station
    sim: SimulationResult
    data_dir: Path
    model_dir: Path
    fit: FitResult


def _station() -> Station:
    data = yaml.safe_load(default_station_path().read_text())
    data = {k: v for k, v in data.items() if not str(k).startswith("_")}
    data["scada"]["gap_tolerance_s"] = 1200
    return station_from_dict(data, "test station")


def write_forecasts(data_dir: Path, horizon: int, seed: int = 0) -> pd.DataFrame:
    """A forecasts.parquet by the contract of docs/architecture.md: the true future intake ± a spread."""
    ep = pd.read_parquet(data_dir / "episodes.parquet").sort_values(["episode_id", "step"])
    rng = np.random.default_rng(seed)
    out = {"episode_id": ep["episode_id"].to_numpy(), "step": ep["step"].to_numpy()}
    q = ep["inflow_m3h"].to_numpy()
    last = ep.groupby("episode_id")["step"].transform("max").to_numpy()
    base = np.arange(len(ep)) - ep["step"].to_numpy()
    for tag, factor in (("q25", 0.95), ("q50", 1.0), ("q75", 1.05)):
        for k in range(1, horizon + 1):
            rows = base + np.minimum(ep["step"].to_numpy() + k, last)
            out[f"fc_{tag}_k{k}"] = q[rows] * factor * (1 + 0.01 * rng.standard_normal(len(ep)))
    frame = pd.DataFrame(out)
    frame.to_parquet(data_dir / "forecasts.parquet", index=False)
    return frame


@pytest.fixture(scope="session")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> Fitted:
    st = _station()
    root = tmp_path_factory.mktemp("emulator")
    sim = simulate_history(st, days=40, seed=3)
    write_history(sim, root / "history.parquet")
    ingest(root / "history.parquet", st, root / "data")
    write_forecasts(root / "data", horizon=20)
    fit = fit_emulator(root / "data", st, root / "model", drift_windows=8)
    return Fitted(st, sim, root / "data", root / "model", fit)


@pytest.fixture(scope="session")
def fitted_gbt(fitted: Fitted, tmp_path_factory: pytest.TempPathFactory) -> Fitted:
    """The paper's pure GBT emulator (``kind="gbt"``) on the same data and split, without the closed-loop checks."""
    root = tmp_path_factory.mktemp("emulator_gbt")
    fit = fit_emulator(fitted.data_dir, fitted.station, root / "model", kind="gbt", checks=False)
    return Fitted(fitted.station, fitted.sim, fitted.data_dir, root / "model", fit)
