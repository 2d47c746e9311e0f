"""Reading the ingest output (through ``wetwell.data``'s checked readers), and a virtual series.

``DIR/grid.parquet``: uniform grid, ``timestamp`` (UTC), canonical columns, ``valid``.
``DIR/episodes.parquet``: ``episode_id``, ``step``, ``timestamp``, ``split`` (train/test), ...
:func:`write_virtual_ingest` writes a stand-in folder by the same contract for tests and
benchmarks (constant level and pump columns: only the intake matters here).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from wetwell.config import IntakeModel, RainSource
from wetwell.errors import DataError
from wetwell.station.intake import RainGauge, generate_intake

GRID = "grid.parquet"
EPISODES = "episodes.parquet"
FORECASTS = "forecasts.parquet"

# Constant stand-ins for the canonical columns this stage does not use (one pump).
_PLACEHOLDERS = {
    "level_m": 6.0,
    "outflow_m3h": 0.0,
    "pump1_power_kw": 0.0,
    "pump1_freq_hz": 0.0,
    "pump1_online": 1,
}


def load_grid_inflow(data_dir: str | Path) -> tuple[pd.Series, dict[str, int]]:
    """The intake on the grid [m³/h], NaN where ``valid`` is False, and counts.

    Returns the series (index ``timestamp``, UTC) and ``{"rows", "invalid"}``.
    """
    from wetwell.data.episodes import load_grid

    path = Path(data_dir) / GRID
    frame = load_grid(data_dir).sort_values("timestamp")
    if frame["timestamp"].duplicated().any():
        raise DataError(f"{path}: duplicate timestamps; re-run ingest")
    values = pd.to_numeric(frame["inflow_m3h"], errors="coerce").to_numpy(dtype=float)
    values = np.where(frame["valid"].to_numpy(dtype=bool), values, np.nan)
    series = pd.Series(
        values, index=pd.DatetimeIndex(frame["timestamp"], name="timestamp"), name="inflow_m3h"
    )
    return series, {"rows": int(len(series)), "invalid": int(np.isnan(values).sum())}


def load_episodes(data_dir: str | Path) -> pd.DataFrame | None:
    """``episodes.parquet`` sorted by (episode_id, step), or None if the folder has none."""
    from wetwell.data.episodes import load_episodes as load

    if not (Path(data_dir) / EPISODES).is_file():
        return None
    return load(data_dir).sort_values(["episode_id", "step"]).reset_index(drop=True)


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
    return virtual_intake_and_rain(model, start, days, step_s, rng, meter_noise_frac)[0]


def virtual_intake_and_rain(
    model: IntakeModel,
    start: str | pd.Timestamp,
    days: float,
    step_s: float,
    rng: np.random.Generator,
    meter_noise_frac: float = 0.015,
    gauge: RainGauge | None = None,
    timezone: str = "UTC",
) -> tuple[pd.Series, pd.DataFrame | None]:
    """:func:`virtual_inflow` and, with ``gauge``, its rain frame (``rain_mm_h``, ``rain_fc_mm_h``
    [mm/h]); ``timezone`` sets the wall clock of the daily rhythm."""
    n = int(round(days * 86400.0 / step_s))
    # A child generator (spawning does not advance ``rng``): the intake of a seed is the same
    # with or without rain.
    frame = generate_intake(
        model, pd.Timestamp(start), n, step_s, rng, gauge=gauge, timezone=timezone, gauge_rng=rng.spawn(1)[0]
    )
    w = frame["inflow_m3h"].to_numpy()
    w = w * (1.0 + meter_noise_frac * rng.standard_normal(n))
    series = pd.Series(w, index=frame.index, name="inflow_m3h")
    rain = frame[["rain_mm_h", "rain_fc_mm_h"]] if gauge is not None else None
    return series, rain


def load_rain(
    data_dir: str | Path, source: RainSource, station_dir: str | Path | None = None
) -> pd.DataFrame:
    """The rain frame a station's ``rain:`` section names (UTC index; ``rain_mm_h``, ``rain_fc_mm_h``).

    From ``source.file`` (relative to ``station_dir``) or, without one, from the columns
    of ``DIR/grid.parquet``. Columns are renamed to the canonical ``rain_mm_h`` and
    ``rain_fc_mm_h``; each keeps its own step (the forecaster puts it on the grid).
    """
    wanted = {source.column: "rain_mm_h"}
    if source.forecast_column:
        wanted[source.forecast_column] = "rain_fc_mm_h"
    if source.file:
        path = Path(source.file)
        if not path.is_absolute() and station_dir is not None:
            path = Path(station_dir) / path
        if not path.is_file():
            raise DataError(
                f"{path}: rain file not found (station file, rain.file); fix the path or drop rain:"
            )
        frame = pd.read_parquet(path) if path.suffix.lower() in {".parquet", ".pq"} else pd.read_csv(path)
    else:
        path = Path(data_dir) / GRID
        frame = pd.read_parquet(path)
    missing = [c for c in ("timestamp", *wanted) if c not in frame.columns]
    if missing:
        raise DataError(
            f"{path}: no column {missing} for rain (found {list(frame.columns)[:10]}); set rain.column / "
            "rain.forecast_column in the station file to the file's names"
        )
    ts = pd.to_datetime(frame["timestamp"], utc=True, errors="coerce")
    if ts.isna().any():
        rows = np.flatnonzero(ts.isna().to_numpy())[:5].tolist()
        raise DataError(f"{path}: column 'timestamp' has unparseable values at rows {rows}; use ISO 8601")
    out = pd.DataFrame(
        {
            new: pd.to_numeric(frame[old], errors="coerce").to_numpy(dtype=float)
            for old, new in wanted.items()
        },
        index=pd.DatetimeIndex(ts, name="timestamp"),
    ).sort_index()
    if out.index.has_duplicates:
        raise DataError(f"{path}: duplicate rain time stamps; de-duplicate the file")
    neg = int((out.to_numpy() < 0).sum())
    if neg:
        raise DataError(
            f"{path}: {neg} negative rain values; rain is >= 0 mm/h (is a missing-value code used?)"
        )
    return out


def write_virtual_ingest(
    folder: str | Path, series: pd.Series, episode_days: float = 1.0, gaps: int = 3, seed: int = 0
) -> pd.DataFrame:
    """A stand-in ingest folder (grid.parquet + episodes.parquet, by the contract) for a series.

    For tests, benchmarks and trying the stage on its own. ``gaps`` invalid stretches of
    1 h are cut into the grid; episodes are the valid stretches cut into pieces of
    ``episode_days``; a seeded random 20 % of them are ``test``. Returns the episodes.
    """
    rng = np.random.default_rng(seed)
    n = len(series)
    step_s = (series.index[1] - series.index[0]).total_seconds()
    valid = np.ones(n, dtype=bool)
    gap_len = int(3600 / step_s)
    for start in rng.choice(np.arange(n // 10, n - n // 10), size=gaps, replace=False):
        valid[start : start + gap_len] = False
    grid = pd.DataFrame(
        {
            "timestamp": series.index,
            "inflow_m3h": np.where(valid, series.to_numpy(), np.nan),
            **_PLACEHOLDERS,
            "valid": valid,
        }
    )
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    grid.to_parquet(folder / GRID, index=False)
    per_ep = int(episode_days * 86400 / step_s)
    rows: list[tuple[int, int, int]] = []
    ep = 0
    d = np.diff(np.concatenate([[0], valid.astype(int), [0]]))
    for a, b in zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True):
        for s in range(a, b, per_ep):
            e = min(b, s + per_ep)
            if e - s >= 20:
                rows.append((ep, s, e))
                ep += 1
    n_ep = len(rows)
    test_ids = set(rng.choice(n_ep, size=max(1, round(0.2 * n_ep)), replace=False).tolist())
    parts = []
    for ep_id, s, e in rows:
        parts.append(
            pd.DataFrame(
                {
                    "episode_id": ep_id,
                    "step": np.arange(e - s),
                    "timestamp": series.index[s:e],
                    "split": "test" if ep_id in test_ids else "train",
                    "inflow_m3h": series.to_numpy()[s:e],
                    **_PLACEHOLDERS,
                }
            )
        )
    episodes = pd.concat(parts, ignore_index=True)
    episodes.to_parquet(folder / EPISODES, index=False)
    return episodes
