"""Episodes: continuous valid stretches of the control grid, and their train/test split.

An episode is a run of consecutive valid grid steps at least ``min_steps`` long (200 in the
paper, no upper cap; DIGEST §5). Each step holds the pumps online, their recorded power and
frequency, intake, outflow and level; the forecasting stage adds forecast columns later.

The split assigns whole episodes, ≈ 80 % of the steps train / 20 % test (by steps, not by
episode count: the paper's 80/20 of episodes assumed many similar ones; a record with a
dozen outages a year has few, long episodes, and 20 % of them could hold most of the
steps). Default ``"chronological"``: the test episodes are the last ones in time, so a model
scored on them has seen nothing after its training period (neighbouring stretches of one
wet week are strongly correlated; a random split would leak them). ``"random"``: episodes
in a seeded random order.

This module also holds the readers other stages use: :func:`load_grid`,
:func:`load_episodes`, :func:`load_view`.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Final, Literal

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station
from wetwell.errors import DataError

SplitMethod = Literal["chronological", "random"]

#: Defaults of the paper (DIGEST §5): episodes of at least 200 steps of its 2-min grid.
MIN_STEPS: Final = 200
TEST_FRAC: Final = 0.2
#: The paper's shortest episode as a duration: 200 steps × 120 s = 6 h 40 min [s].
MIN_EPISODE_S: Final = MIN_STEPS * 120.0
#: ... and never fewer steps than this: longer than the paper's 20-step forecast horizon
#: (DIGEST §3), and a day at an hourly step.
MIN_EPISODE_STEPS: Final = 24


def min_steps_for(step_s: float) -> int:
    """Shortest episode [grid steps] at a grid step of ``step_s`` [s]: the paper's 6 h 40 min
    (200 steps at 2 min; 27 at 15 min), at least :data:`MIN_EPISODE_STEPS` (24 at 1 h)."""
    return max(MIN_EPISODE_STEPS, int(np.ceil(MIN_EPISODE_S / step_s - 1e-9)))


DEFAULT_SPLIT: Final[SplitMethod] = "chronological"

GRID_FILE: Final = "grid.parquet"
VIEW_FILE: Final = "view4min.parquet"
EPISODES_FILE: Final = "episodes.parquet"
EPISODES_JSON: Final = "episodes.json"
QUALITY_JSON: Final = "quality.json"
#: Written into every ingest output folder; ``--force`` replaces only a folder that holds it.
MARKER_FILE: Final = ".wetwell-ingest"
OUTPUT_FILES: Final = (GRID_FILE, VIEW_FILE, EPISODES_FILE, EPISODES_JSON, QUALITY_JSON, MARKER_FILE)

_BASE_SIGNALS: Final = ("level_m", "inflow_m3h", "outflow_m3h")
_PUMP_COLUMN = re.compile(r"^pump(\d+)_(power_kw|freq_hz|online)$")


def valid_runs(valid: npt.ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Start and end (exclusive) indices of every run of True in ``valid``."""
    v = np.asarray(valid, dtype=bool)
    edges = np.diff(np.concatenate([[0], v.astype(np.int8), [0]]))
    return np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)


def cap_runs(
    starts: npt.ArrayLike, ends: npt.ArrayLike, max_steps: int | None
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Runs ``[start, end)`` longer than ``max_steps`` cut into ``ceil(length / max_steps)``
    consecutive runs of near-equal length (a historian without outages writes one long run,
    which no split can share between train and test). ``None``: the runs as they are."""
    s0, e0 = np.asarray(starts, dtype=np.int64), np.asarray(ends, dtype=np.int64)
    if max_steps is None:
        return s0, e0
    if max_steps < 1:
        raise ValueError(f"max_steps must be at least 1, got {max_steps}")
    pieces = np.maximum(-(-(e0 - s0) // max_steps), 1)
    owner = np.repeat(np.arange(s0.size), pieces)
    k = np.arange(int(pieces.sum())) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    length = (e0 - s0)[owner]
    cut_s = s0[owner] + (k * length) // pieces[owner]
    cut_e = s0[owner] + ((k + 1) * length) // pieces[owner]
    return cut_s.astype(np.int64), cut_e.astype(np.int64)


def cut_episodes(grid: pd.DataFrame, min_steps: int = MIN_STEPS) -> pd.DataFrame:
    """Episodes of ``grid`` in long format: ``episode_id``, ``step``, then the grid's columns.

    ``grid`` needs a ``valid`` column; the episodes drop it (every step in one is valid).
    Episodes are numbered 0, 1, … in time order.
    """
    if min_steps < 1:
        raise ValueError(f"min_steps must be at least 1, got {min_steps}")
    starts, ends = valid_runs(grid["valid"].to_numpy())
    keep = (ends - starts) >= min_steps
    starts, ends = starts[keep], ends[keep]
    lengths = ends - starts
    episode_id = np.repeat(np.arange(lengths.size, dtype=np.int64), lengths)
    step = np.arange(int(lengths.sum()), dtype=np.int64) - np.repeat(np.cumsum(lengths) - lengths, lengths)
    rows = np.repeat(starts, lengths) + step
    body = grid.drop(columns="valid").iloc[rows].reset_index(drop=True)
    body.insert(0, "step", step)
    body.insert(0, "episode_id", episode_id)
    return body


def split_episodes(
    steps: int | npt.ArrayLike,
    method: SplitMethod = DEFAULT_SPLIT,
    seed: int = 0,
    test_frac: float = TEST_FRAC,
) -> npt.NDArray[np.str_]:
    """``"train"``/``"test"`` for each episode id ``0 … n-1`` (ids in time order).

    ``steps``: the length of each episode [steps] (n,), or a count n of equal-length
    episodes. The share goes by steps: the test episodes are the ones whose steps make the
    share of all steps closest to ``test_frac`` — ``"chronological"``: the last episodes in
    time, as many as bring the share closest; ``"random"``: episodes drawn in a seeded random
    order (``numpy.random.default_rng(seed)``), each kept when it brings the share closer (the
    first drawn if none does). At least one episode on each side when there are two
    or more; so one long last episode is taken even when it alone holds far more than
    ``test_frac`` (``episodes.json`` reports the share reached, ``test_steps_frac``).
    """
    if not 0.0 < test_frac < 1.0:
        raise ValueError(f"test_frac must lie in (0, 1), got {test_frac}")
    lengths = np.ones(steps) if isinstance(steps, int | np.integer) else np.asarray(steps, dtype=float)
    n_episodes = lengths.size
    if np.any(lengths <= 0):
        raise ValueError(f"every episode needs at least one step, got lengths {lengths[lengths <= 0][:5]}")
    labels = np.full(n_episodes, "train", dtype="<U5")
    if n_episodes < 2:
        return labels
    target = test_frac * lengths.sum()
    if method == "chronological":
        # The last 1 … n-1 episodes; the fewest of equally close shares wins.
        tail_steps = np.cumsum(lengths[::-1])[:-1]
        n_test = int(np.argmin(np.abs(tail_steps - target))) + 1
        labels[n_episodes - n_test :] = "test"
    elif method == "random":
        # Draw in a seeded order; keep an episode when it brings the test steps closer to the target.
        order = np.random.default_rng(seed).permutation(n_episodes)
        test: list[int] = []
        taken = 0.0
        for i in order:
            if abs(taken + lengths[i] - target) < abs(taken - target) and len(test) < n_episodes - 1:
                test.append(int(i))
                taken += lengths[i]
        labels[test or [order[0]]] = "test"
    else:
        raise ValueError(f"split must be 'chronological' or 'random', got {method!r}")
    return labels


def split_warnings(
    episodes: pd.DataFrame, station: Station, test_frac: float, share_tolerance: float = 0.1
) -> list[str]:
    """What a reader of scores on the test episodes should know about the split.

    Warns when the test share of the steps is more than ``share_tolerance`` from ``test_frac``,
    when a pump runs only in the test episodes (the models never saw it run), and when the
    test episodes hold intake more than 10 % above the highest in training (extrapolation).
    """
    test = (episodes["split"] == "test").to_numpy()
    return split_warnings_of(
        test, lambda name: episodes[name].to_numpy(), station, test_frac, share_tolerance
    )


def split_warnings_of(
    test: npt.NDArray[np.bool_],
    column: Callable[[str], npt.NDArray[np.float64]],
    station: Station,
    test_frac: float,
    share_tolerance: float = 0.1,
    min_steps: int = 1,
) -> list[str]:
    """:func:`split_warnings` on the episode steps: ``test`` (steps,) marks the test steps and
    ``column(name)`` gives a canonical signal on the same steps (read one at a time)."""
    out: list[str] = []
    if not test.any() or test.all():
        return out
    share = float(test.mean())
    if abs(share - test_frac) > share_tolerance:
        out.append(
            f"the test episodes hold {share:.0%} of the steps, far from --test-frac {test_frac:.0%}: "
            f"the history has few, long episodes (cut them shorter with `wetwell ingest --max-steps N`, "
            f"e.g. --max-steps {max(test.size // 10, 2 * min_steps)})"
        )
    for i, pump in enumerate(station.pumps):
        power = column(station.pump_columns(i)[0])
        runs_train = bool((power[~test] > 0).any())
        runs_test = bool((power[test] > 0).any())
        if runs_test and not runs_train:
            out.append(f"pump {pump.name} runs only in the test episodes: the models never saw it run")
    inflow = column("inflow_m3h")
    q_train = float(np.nanmax(inflow[~test], initial=0.0))
    q_test = float(np.nanmax(inflow[test], initial=0.0))
    if q_test > 1.1 * q_train:
        out.append(
            f"the test episodes hold intake up to {q_test:,.0f} m3/h, training only up to "
            f"{q_train:,.0f} m3/h: scores on the highest flows are extrapolation"
        )
    return out


def episodes_summary(episodes: pd.DataFrame) -> dict[str, int | float]:
    """The figures of ``episodes.json``; ``test_steps_frac`` = test steps / all steps."""
    first = episodes.drop_duplicates("episode_id")
    lengths = episodes.groupby("episode_id").size().to_numpy()
    return episodes_summary_of(lengths, first["split"].to_numpy())


def episodes_summary_of(lengths: npt.ArrayLike, labels: npt.ArrayLike) -> dict[str, int | float]:
    """:func:`episodes_summary` from each episode's length [steps] and label (``train``/``test``)."""
    n = np.asarray(lengths, dtype=np.int64)
    test = np.asarray(labels) == "test"
    total = int(n.sum())
    return {
        "n_episodes": int(n.size),
        "n_train": int((~test).sum()),
        "n_test": int(test.sum()),
        "steps_total": total,
        "steps_min": int(n.min()) if n.size else 0,
        "steps_max": int(n.max()) if n.size else 0,
        "test_steps_frac": float(n[test].sum()) / total if total else 0.0,
    }


# ---------------------------------------------------------------- readers for other stages


def _read(path: Path, what: str) -> pd.DataFrame:
    if not path.is_file():
        raise DataError(
            f"{path}: {what} not found; run `wetwell ingest SCADA_FILE --out {path.parent}` first"
        )
    try:
        return pd.read_parquet(path)
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise DataError(f"{path}: cannot read {what} ({err}); re-run `wetwell ingest`") from None


def _check_columns(frame: pd.DataFrame, path: Path, needed: list[str], station: Station | None) -> None:
    missing = [c for c in needed if c not in frame.columns]
    pumps = sorted({int(m.group(1)) for c in frame.columns if (m := _PUMP_COLUMN.match(str(c)))})
    if not pumps:
        missing.append("pump1_power_kw …")
    elif station is not None and pumps != list(range(1, station.n_pumps + 1)):
        raise DataError(
            f"{path}: columns for pumps {pumps}, but station {station.name!r} has {station.n_pumps} pumps; "
            f"re-run `wetwell ingest` with this station file"
        )
    else:
        for n in pumps:
            missing += [
                c for c in (f"pump{n}_power_kw", f"pump{n}_freq_hz", f"pump{n}_online") if c not in frame
            ]
    if missing:
        raise DataError(
            f"{path}: missing column(s) {', '.join(missing)}; it was not written by `wetwell ingest` "
            f"or by an older version — re-run the ingest"
        )
    if not isinstance(frame["timestamp"].dtype, pd.DatetimeTZDtype):
        raise DataError(f"{path}: column 'timestamp' is {frame['timestamp'].dtype}, expected UTC datetimes")


def load_grid(out_dir: str | Path, station: Station | None = None) -> pd.DataFrame:
    """The uniform control grid of an ingest folder (``grid.parquet``), checked.

    Columns: ``timestamp`` (UTC, step start), canonical signals, ``valid``. Pass ``station`` to
    check that its pumps match.
    """
    path = Path(out_dir) / GRID_FILE
    frame = _read(path, "the control grid")
    _check_columns(frame, path, ["timestamp", *_BASE_SIGNALS, "valid"], station)
    return frame


def load_view(out_dir: str | Path, station: Station | None = None) -> pd.DataFrame:
    """The smoothed 4-min view (``view4min.parquet``), checked; rows above the alarm level are absent."""
    path = Path(out_dir) / VIEW_FILE
    frame = _read(path, "the 4-min view")
    _check_columns(frame, path, ["timestamp", *_BASE_SIGNALS, "valid"], station)
    _check_emulator_signals(frame, path)
    return frame


def _check_emulator_signals(frame: pd.DataFrame, path: Path) -> None:
    """The emulator learns level, outflow and every pump's power: an ingest of a partial
    export (timestamps and inflow only) serves the forecasts, not the emulator."""
    pumps = sorted({int(m.group(1)) for c in frame.columns if (m := _PUMP_COLUMN.match(str(c)))})
    needed = ["level_m", "outflow_m3h", *[f"pump{n}_power_kw" for n in pumps]]
    empty = [c for c in needed if not frame[c].notna().any()]
    if empty:
        raise DataError(
            f"{path}: the emulator needs {', '.join(needed)}; this ingest has no value for "
            f"{', '.join(empty)} (the export had no such column: see quality.json notes). Add them to "
            f"the export or map them under scada.columns, and re-run `wetwell ingest`"
        )


def load_episodes(out_dir: str | Path, station: Station | None = None) -> pd.DataFrame:
    """The episodes of an ingest folder (``episodes.parquet``, long format), checked.

    Columns: ``episode_id``, ``step``, ``timestamp``, ``split`` (``train``/``test``), canonical
    signals. The step count is checked against ``episodes.json``.
    """
    root = Path(out_dir)
    path = root / EPISODES_FILE
    frame = _read(path, "the episodes")
    _check_columns(frame, path, ["episode_id", "step", "timestamp", "split", *_BASE_SIGNALS], station)
    bad_split = set(frame["split"].unique()) - {"train", "test"}
    if bad_split:
        raise DataError(f"{path}: column 'split' holds {sorted(bad_split)}, expected only 'train' and 'test'")
    summary_path = root / EPISODES_JSON
    if summary_path.is_file():
        summary = json.loads(summary_path.read_text())
        if summary.get("steps_total") != len(frame):
            raise DataError(
                f"{path}: {len(frame)} steps but {summary_path.name} says {summary.get('steps_total')}; "
                f"the folder mixes two ingests — re-run `wetwell ingest`"
            )
    return frame
