from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from wetwell.config import Station
from wetwell.data.ingest import ingest
from wetwell.emulator.fit import fit_emulator
from wetwell.station.simulate import simulate_history, write_history


@pytest.fixture(scope="session")
def folders(tmp_path_factory: pytest.TempPathFactory, station: Station) -> tuple[Path, Path]:
    """Data and emulator folders for sweep jobs: 8 simulated days → ingest → a forecasts.parquet
    (the true future intake × 0.95 / 1 / 1.05 for q25 / q50 / q75, 20 leads) → emulator."""
    root = tmp_path_factory.mktemp("sweepjobs")
    write_history(simulate_history(station, days=8, seed=2), root / "history.parquet")
    ingest(root / "history.parquet", station, root / "data")
    ep = pd.read_parquet(root / "data" / "episodes.parquet").sort_values(["episode_id", "step"])
    q = ep["inflow_m3h"].to_numpy()
    last = ep.groupby("episode_id")["step"].transform("max").to_numpy()
    base = np.arange(len(ep)) - ep["step"].to_numpy()
    cols: dict[str, np.ndarray] = {"episode_id": ep["episode_id"].to_numpy(), "step": ep["step"].to_numpy()}
    for tag, factor in (("q25", 0.95), ("q50", 1.0), ("q75", 1.05)):
        for k in range(1, 21):
            cols[f"fc_{tag}_k{k}"] = q[base + np.minimum(ep["step"].to_numpy() + k, last)] * factor
    pd.DataFrame(cols).to_parquet(root / "data" / "forecasts.parquet", index=False)
    fit_emulator(root / "data", station, root / "model", checks=False, drift=False)
    return root / "data", root / "model"
