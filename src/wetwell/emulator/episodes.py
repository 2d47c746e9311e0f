"""Episodes as flat numpy arrays, with the forecast columns each observation variant needs.

All episodes of an ingest folder are loaded once into flat arrays (intake, pumps online,
recorded level and power, forecasts) with an offset and a length per episode, so a step of
the environment is array indexing plus the vectorised models.

Forecast variants (DIGEST §6, §7):

* ``"none"``: no forecast columns;
* ``"probabilistic"``: ``fc_q25_k1 … fc_q25_kH, fc_q50_…, fc_q75_…`` [m³/h] from
  ``DIR/forecasts.parquet`` (written by the forecast stage; keyed by episode_id, step);
* ``"perfect"``: ``fc_true_k1 … fc_true_kH`` [m³/h], the recorded intake k steps ahead; past
  the episode's last step the last value is held.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Final, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.data.episodes import load_episodes
from wetwell.errors import ConfigError, DataError
from wetwell.observation import QUANTILES, ObsLayout, forecast_names

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ForecastVariant = Literal["none", "probabilistic", "perfect"]
#: The paper's forecast horizon: 20 steps (DIGEST §3, §6).
DEFAULT_HORIZON: Final = 20
FORECASTS_FILE: Final = "forecasts.parquet"
_FC_COLUMN: Final = re.compile(r"^fc_q(\d+)_k(\d+)$")


def obs_names(station: Station, variant: str, horizon: int) -> tuple[str, ...]:
    """The standard observation layout's names (:meth:`wetwell.observation.ObsLayout.standard`)."""
    return ObsLayout.standard(station, variant, horizon).names


@dataclass(frozen=True)
class EpisodeBank:
    """Episodes in flat arrays: episode ``e`` is rows ``start[e] : start[e] + length[e]``.

    ``inflow_m3h`` (N,), ``online`` (N, n_pumps) bool, ``level_m`` (N,) and ``power_kw``
    (N, n_pumps) recorded; ``forecast`` (N, F) [m³/h] in the order of ``forecast_columns``.
    """

    episode_id: IntArray
    split: npt.NDArray[np.str_]
    start: IntArray
    length: IntArray
    inflow_m3h: FloatArray
    online: npt.NDArray[np.bool_]
    level_m: FloatArray
    power_kw: FloatArray
    forecast: FloatArray
    forecast_columns: tuple[str, ...]
    variant: str
    horizon: int
    timestamp_ns: npt.NDArray[np.int64] | None = None  # (N,) step start, UTC [ns since 1970]

    @property
    def n_episodes(self) -> int:
        return int(self.start.size)

    def select(self, split: str) -> EpisodeBank:
        """The episodes of one split (``train``/``test``); the flat arrays are shared."""
        keep = self.split == split
        if not keep.any():
            raise DataError(
                f"no {split!r} episodes in the ingest folder; re-run `wetwell ingest` with --test-frac"
            )
        return replace(
            self,
            episode_id=self.episode_id[keep],
            split=self.split[keep],
            start=self.start[keep],
            length=self.length[keep],
        )


def read_forecasts(data_dir: str | Path, horizon: int | None = None) -> tuple[pd.DataFrame, int]:
    """``DIR/forecasts.parquet`` by its contract (docs/architecture.md) and its horizon H.

    Uses the forecast stage's own reader when it provides one.
    """
    path = Path(data_dir) / FORECASTS_FILE
    if not path.is_file():
        raise DataError(
            f"{path}: not found; the 'probabilistic' observation needs the episode forecasts — run "
            f"`wetwell forecast fit --data {Path(data_dir)}` first, or use forecasts='none'/'perfect'"
        )
    try:
        frame = pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise DataError(f"{path}: cannot read the forecasts ({err}); re-run `wetwell forecast fit`") from None
    missing = [c for c in ("episode_id", "step") if c not in frame.columns]
    leads: dict[int, set[int]] = {}
    for c in frame.columns:
        if m := _FC_COLUMN.match(str(c)):
            leads.setdefault(int(m.group(1)), set()).add(int(m.group(2)))
    h_file = min((max(v) for v in leads.values()), default=0)
    for q in QUANTILES:
        if q not in leads or leads[q] != set(range(1, max(leads[q]) + 1)):
            missing.append(f"fc_q{q}_k1 … fc_q{q}_kH")
    if missing:
        raise DataError(
            f"{path}: missing column(s) {', '.join(missing)}; expected fc_q25/q50/q75 × k = 1…H [m³/h]"
        )
    h = h_file if horizon is None else horizon
    if h > h_file or h < 1:
        raise ConfigError(f"horizon={h}: {path} holds forecasts for k = 1…{h_file} steps")
    return frame, h


def load_bank(
    data_dir: str | Path, station: Station, variant: str = "none", horizon: int | None = None
) -> EpisodeBank:
    """Load every episode of an ingest folder, with the forecasts of ``variant``."""
    forecast_names(variant, 1)  # validates the variant
    frame = load_episodes(data_dir, station).sort_values(["episode_id", "step"]).reset_index(drop=True)
    path = Path(data_dir) / "episodes.parquet"
    ep = frame["episode_id"].to_numpy(dtype=np.int64)
    bounds = np.flatnonzero(np.diff(ep)) + 1
    start = np.concatenate([[0], bounds]).astype(np.int64)
    length = np.diff(np.concatenate([start, [len(frame)]])).astype(np.int64)
    step = frame["step"].to_numpy(dtype=np.int64)
    if np.any(step != np.arange(len(frame)) - np.repeat(start, length)):
        raise DataError(
            f"{path}: steps of some episode are not 0, 1, 2, … without holes; re-run `wetwell ingest`"
        )
    cols = {c: frame[c].to_numpy(dtype=float) for c in ("inflow_m3h", "level_m")}
    for name, v in cols.items():
        if not np.isfinite(v).all():
            raise DataError(
                f"{path}: column {name} has {int((~np.isfinite(v)).sum())} missing values in episodes"
            )
    online = np.column_stack(
        [frame[station.pump_columns(i)[2]].to_numpy() > 0 for i in range(station.n_pumps)]
    )
    power = np.column_stack(
        [frame[station.pump_columns(i)[0]].to_numpy(dtype=float) for i in range(station.n_pumps)]
    )
    h = DEFAULT_HORIZON if horizon is None else horizon
    if variant == "probabilistic":
        fc_frame, h = read_forecasts(data_dir, horizon)
        names = forecast_names(variant, h)
        merged = frame[["episode_id", "step"]].merge(
            fc_frame[["episode_id", "step", *names]], how="left", on=["episode_id", "step"]
        )
        fc = merged[names].to_numpy(dtype=float)
        bad = ~np.isfinite(fc).all(axis=1)
        if bad.any():
            first = frame.loc[bad, ["episode_id", "step"]].iloc[0].tolist()
            raise DataError(
                f"{Path(data_dir) / FORECASTS_FILE}: no complete forecast for {int(bad.sum())} episode steps "
                f"(first: episode {first[0]}, step {first[1]}); re-run `wetwell forecast fit` on this ingest folder"
            )
    elif variant == "perfect":
        names = forecast_names(variant, h)
        k = np.arange(1, h + 1)
        last = np.repeat(start + length - 1, length)
        rows = np.minimum(np.arange(len(frame))[:, None] + k[None, :], last[:, None])
        fc = cols["inflow_m3h"][rows]
    else:
        names, fc = [], np.zeros((len(frame), 0))
    split = frame["split"].to_numpy()[start].astype(str)
    return EpisodeBank(
        episode_id=ep[start],
        split=split,
        start=start,
        length=length,
        inflow_m3h=cols["inflow_m3h"],
        online=online,
        level_m=cols["level_m"],
        power_kw=power,
        forecast=np.ascontiguousarray(fc),
        forecast_columns=tuple(names),
        variant=variant,
        horizon=h,
        timestamp_ns=pd.DatetimeIndex(pd.to_datetime(frame["timestamp"], utc=True)).as_unit("ns").asi8
        if "timestamp" in frame.columns
        else None,
    )
