"""Reading the ingest output by its contract (docs/architecture.md), and a virtual series.

``DIR/grid.parquet``: uniform grid, ``timestamp`` (UTC), ``inflow_m3h``, ``valid``.
``DIR/episodes.parquet``: ``episode_id``, ``step``, ``timestamp``, ``split`` (train/test), ...
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from wetwell.config import IntakeModel
from wetwell.errors import DataError
from wetwell.station.intake import generate_intake

GRID = "grid.parquet"
EPISODES = "episodes.parquet"
FORECASTS = "forecasts.parquet"


def _read(path: Path, needed: tuple[str, ...]) -> pd.DataFrame:
    if not path.is_file():
        raise DataError(f"{path}: not found; run the ingest stage (`wetwell data ...`) to produce it")
    frame = pd.read_parquet(path)
    missing = [c for c in needed if c not in frame.columns]
    if missing:
        raise DataError(
            f"{path}: missing column(s) {missing} (found {list(frame.columns)[:10]}); see docs/architecture.md"
        )
    frame["timestamp"] = pd.to_datetime(frame["timestamp"], utc=True)
    return frame


def load_grid_inflow(data_dir: str | Path) -> tuple[pd.Series, dict[str, int]]:
    """The intake on the grid [m³/h], NaN where ``valid`` is False, and counts.

    Returns the series (index ``timestamp``, UTC) and ``{"rows", "invalid"}``.
    """
    path = Path(data_dir) / GRID
    frame = _read(path, ("timestamp", "inflow_m3h"))
    frame = frame.sort_values("timestamp")
    if frame["timestamp"].duplicated().any():
        raise DataError(f"{path}: duplicate timestamps; re-run ingest")
    values = pd.to_numeric(frame["inflow_m3h"], errors="coerce").to_numpy(dtype=float)
    valid = (
        frame["valid"].to_numpy(dtype=bool) if "valid" in frame.columns else np.ones(len(frame), dtype=bool)
    )
    values = np.where(valid, values, np.nan)
    series = pd.Series(
        values, index=pd.DatetimeIndex(frame["timestamp"], name="timestamp"), name="inflow_m3h"
    )
    return series, {"rows": int(len(series)), "invalid": int(np.isnan(values).sum())}


def load_episodes(data_dir: str | Path) -> pd.DataFrame | None:
    """``episodes.parquet`` sorted by (episode_id, step), or None if the folder has none."""
    path = Path(data_dir) / EPISODES
    if not path.is_file():
        return None
    frame = _read(path, ("episode_id", "step", "timestamp", "split"))
    bad = sorted(set(frame["split"].unique()) - {"train", "test"})
    if bad:
        raise DataError(f"{path}: column 'split' has values {bad}; expected 'train' or 'test'")
    return frame.sort_values(["episode_id", "step"]).reset_index(drop=True)


def virtual_inflow(
    model: IntakeModel,
    start: str | pd.Timestamp,
    days: float,
    step_s: float,
    rng: np.random.Generator,
    meter_noise_frac: float = 0.015,
) -> pd.Series:
    """Virtual-station intake [m³/h] on a uniform grid, with white meter noise (a share of the value).

    The default noise matches ``virtual.recorder.flow_noise_frac`` of the default station.
    """
    n = int(round(days * 86400.0 / step_s))
    frame = generate_intake(model, pd.Timestamp(start), n, step_s, rng)
    w = frame["inflow_m3h"].to_numpy()
    w = w * (1.0 + meter_noise_frac * rng.standard_normal(n))
    return pd.Series(w, index=frame.index, name="inflow_m3h")
