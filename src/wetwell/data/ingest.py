"""Ingest a utility's SCADA history: read, map, check, resample, cut into episodes, write.

``ingest(path, station, out_dir)`` runs the whole stage and writes the folder described in
``docs/architecture.md`` (grid, 4-min view, episodes, ``quality.json``, ``episodes.json``).
Everything is checked before anything is written, and the folder is written under a
temporary name and renamed at the end, so a bad file never leaves half an output behind.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import signal
import tempfile
import threading
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from wetwell.config import ScadaMap, Station
from wetwell.data.columns import (
    MappedSignals,
    find_column,
    map_columns,
    mapped_export_columns,
    parse_timestamps,
    per_record_volumes_to_m3h,
    required_signals,
)
from wetwell.data.episodes import (
    DEFAULT_SPLIT,
    EPISODES_FILE,
    EPISODES_JSON,
    GRID_FILE,
    MARKER_FILE,
    MIN_STEPS,
    QUALITY_JSON,
    TEST_FRAC,
    VIEW_FILE,
    SplitMethod,
    cut_episodes,
    episodes_summary,
    split_episodes,
    split_warnings,
    valid_runs,
)
from wetwell.data.quality import (
    QualityRules,
    check_level_unit,
    clip_zero_offsets,
    mass_balance,
    pumps_out_of_service,
    quality_mask,
)
from wetwell.data.resample import (
    VIEW_STEP_S,
    grid_edges_ns,
    grid_frame,
    resample_time_weighted,
    steps_touched,
)
from wetwell.data.source import Source
from wetwell.data.tables import read_export, strip_header_rows
from wetwell.errors import DataError

FloatArray = npt.NDArray[np.float64]

#: Gaps listed one by one in quality.json (all are counted).
_MAX_GAPS_LISTED = 50
_NS = 1_000_000_000


@dataclass
class IngestResult:
    """What :func:`ingest` wrote to ``out_dir`` and the frames it wrote."""

    out_dir: Path
    quality: dict[str, Any]
    summary: dict[str, Any]
    grid: pd.DataFrame = field(repr=False)
    view: pd.DataFrame = field(repr=False)
    episodes: pd.DataFrame = field(repr=False)


# ---------------------------------------------------------------- reading


def read_table(path: str | Path, scada: ScadaMap | None = None) -> tuple[pd.DataFrame, Source]:
    """Read a SCADA export as it is (``wetwell.data.tables.read_export``; header rows kept)."""
    table = read_export(path, scada or ScadaMap())
    return table.frame, table.source


# ---------------------------------------------------------------- the stage


def _gaps(times_ns: npt.NDArray[np.int64], tolerance_s: float) -> dict[str, Any]:
    dt_s = np.diff(times_ns) / _NS
    where = np.flatnonzero(dt_s > tolerance_s)
    listed = [
        {
            "start": pd.Timestamp(int(times_ns[i]), tz="UTC").isoformat(),
            "end": pd.Timestamp(int(times_ns[i + 1]), tz="UTC").isoformat(),
            "duration_s": float(dt_s[i]),
        }
        for i in where[np.argsort(-dt_s[where], kind="stable")][:_MAX_GAPS_LISTED]
    ]
    return {
        "tolerance_s": tolerance_s,
        "count": int(where.size),
        "total_s": float(dt_s[where].sum()),
        "longest_s": float(dt_s[where].max()) if where.size else 0.0,
        "longest": listed,
    }


def _timestamp_column(frame: pd.DataFrame, station: Station, source: Source) -> str:
    wanted = station.scada.timestamp.column
    column = find_column(frame, wanted)
    if column is None:
        raise DataError(
            f"{source.name}: no timestamp column {wanted!r}; columns in the file: "
            f"{', '.join(map(str, frame.columns))}. Set scada.timestamp.column in the station file"
        )
    return column


def _check_out_dir(out_dir: Path, overwrite: bool, protected: tuple[Path, ...] = ()) -> None:
    """Refuse an output folder that would destroy anything but an earlier ingest output.

    ``protected``: the input and station files, which must not lie inside it.
    """
    if not out_dir.exists():
        return
    if not out_dir.is_dir():
        raise DataError(f"{out_dir}: is a file, not a folder; choose a folder name for --out")
    target = out_dir.resolve()
    if target == Path.cwd().resolve() or target in Path.cwd().resolve().parents:
        raise DataError(
            f"{out_dir}: is the current folder (or holds it); choose a new folder such as data/ for --out"
        )
    for path in protected:
        if target in path.resolve().parents:
            raise DataError(
                f"{out_dir}: holds {path}, an input of this command; choose another folder for --out"
            )
    if not any(out_dir.iterdir()):
        return
    if not overwrite:
        raise DataError(
            f"{out_dir}: exists and is not empty; choose a new folder or pass --force to replace it "
            f"(files of later stages in it, such as forecasts.parquet, would be removed)"
        )
    if not (out_dir / MARKER_FILE).is_file():
        raise DataError(
            f"{out_dir}: --force replaces only a folder an earlier `wetwell ingest` wrote (it holds "
            f"{MARKER_FILE}); this one does not, so it is left alone: choose another folder for --out"
        )


def ingest(
    path: str | Path,
    station: Station,
    out_dir: str | Path,
    *,
    min_steps: int = MIN_STEPS,
    split: SplitMethod = DEFAULT_SPLIT,
    seed: int = 0,
    test_frac: float = TEST_FRAC,
    view_step_s: float | None = None,
    rules: QualityRules = QualityRules(),
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
    station_file: str | Path | None = None,
) -> IngestResult:
    """Ingest the SCADA export ``path`` for ``station`` into ``out_dir``.

    ``min_steps``: shortest episode [grid steps]; ``split``: ``"chronological"`` (test after
    train, the default) or ``"random"`` (seeded by ``seed``); ``test_frac``: share of the
    steps put in test (whole episodes, docs/ingest.md §6); ``view_step_s`` [s]: step of the smoothed view for the outflow model (default: 240 s, or
    the control step when that is coarser).
    Raises DataError (bad file) or ConfigError (bad column map); writes nothing then.
    """
    say = progress or (lambda _msg: None)
    if view_step_s is None:
        # The paper's 4-min view; a station whose step is coarser than 4 min views at its step.
        view_step_s = max(VIEW_STEP_S, station.step_s)
    out = Path(out_dir)
    protected = (Path(path),) + ((Path(station_file),) if station_file is not None else ())
    _check_out_dir(out, overwrite, protected)
    _remove_stale_temporaries(out)
    say("reading")
    wanted = [station.scada.timestamp.column] + [
        spec.column if (spec := station.scada.columns.get(name)) is not None else name
        for name in station.canonical_columns
    ]
    table = read_export(path, station.scada, wanted)
    ts_col = _timestamp_column(table.frame, station, table.source)
    table = strip_header_rows(table, station.scada, ts_col, mapped_export_columns(table.frame, station))
    frame, source = table.frame, table.source
    if len(frame) == 0:
        raise DataError(f"{source.name}: {source.skipped} header row(s) under the header and no records")
    say("parsing timestamps and mapping columns")
    times = parse_timestamps(frame[ts_col], station.scada.timestamp, source)
    mapped = map_columns(
        frame, station, source, units_row=table.header_rows[0] if table.header_rows else None
    )
    records_read = len(frame)
    del frame

    # Drop what cannot be placed in time, sort, resolve duplicate timestamps (keep the last
    # record written, as a historian's correction overwrites), counting each.
    keep = np.ones(records_read, dtype=bool)
    dropped: dict[str, int] = {}
    for reason, mask in times.dropped.items():
        dropped[reason] = int(mask.sum())
        keep &= ~mask
    positions = np.flatnonzero(keep)
    ns_file = times.utc_ns[positions]
    out_of_order = int(np.count_nonzero(np.diff(ns_file) < 0))
    order = positions[np.argsort(ns_file, kind="stable")]
    t_sorted = times.utc_ns[order]
    dup_time = np.zeros(order.size, dtype=bool)
    dup_time[:-1] = t_sorted[1:] == t_sorted[:-1]  # a later record has the same time: drop this one
    in_group = dup_time.copy()
    in_group[1:] |= dup_time[:-1]
    rows = order[in_group]  # only the records that share a time are compared in full
    group = pd.DataFrame({"_t": times.utc_ns[rows], **{k: v[rows] for k, v in mapped.values.items()}})
    dup_exact = group.duplicated(keep="last").to_numpy()
    dropped["duplicate_exact"] = int(dup_exact.sum())
    dropped["duplicate_conflicting"] = int(dup_time.sum()) - dropped["duplicate_exact"]
    order = order[~dup_time]
    if order.size < 2:
        raise DataError(
            f"{source.name}: only {order.size} record(s) with a usable timestamp; nothing to resample"
        )
    times_ns = times.utc_ns[order]
    values = {k: v[order] for k, v in mapped.values.items()}
    unparsable = {k: v[order] for k, v in mapped.unparsable.items()}
    notes = dict(mapped.notes)
    for name, to_m3 in mapped.per_record_m3.items():
        values[name] = per_record_volumes_to_m3h(
            times_ns, values[name] * to_m3, station.scada.gap_tolerance_s
        )
        notes[f"{name}_volume"] = (
            f"volumes per record ({mapped.sources[name][1]}) divided by each record's own interval "
            f"(to the next record) to m3/h"
        )

    say("checking quality")
    check_level_unit(values["level_m"], order, station, source, mapped.sources["level_m"][1], rules)
    offsets = clip_zero_offsets(values, station, station.scada.zero_offset_frac)
    for name in ("level_m", "inflow_m3h"):
        if name not in mapped.present:
            continue
        if not np.isfinite(values[name]).any():
            column = mapped.sources[name][0]
            raise DataError(
                f"{source.name}: required signal {name} (column {column!r}) has no numeric value in "
                f"{order.size} records; check scada.columns.{name}.column"
            )
    times_s = (times_ns - times_ns[0]) / _NS
    cleaned, signal_quality = quality_mask(times_s, values, unparsable, mapped.sources, station, rules)
    for name, count in offsets.items():
        signal_quality[name].zero_offsets = count
    validity = _handle_empty_signals(station, mapped, values, cleaned, notes)
    del values, unparsable  # the cleaned signals replace them (memory: ~20 arrays of n records)
    _fill_offline_readings(station, mapped, cleaned, notes)
    out_of_service = pumps_out_of_service(times_s, cleaned, station, rules)
    _apply_out_of_service(station, mapped, cleaned, validity, out_of_service, notes)
    for name, note in notes.items():
        if name in signal_quality:
            signal_quality[name].note = note

    say("resampling")
    tol = station.scada.gap_tolerance_s
    columns = station.canonical_columns
    states = [station.pump_columns(i)[2] for i in range(station.n_pumps)]
    res = resample_time_weighted(times_ns, cleaned, station.step_s, tol)
    grid = grid_frame(res, columns, validity, states)
    uncovered = {k: int((~res.full(k)).sum()) for k in validity}
    del res
    edges_v = grid_edges_ns(int(times_ns[0]), int(times_ns[-1]), view_step_s)
    res_v = resample_time_weighted(times_ns, cleaned, view_step_s, tol, edges_ns=edges_v)
    view_full = grid_frame(res_v, columns, validity, states)
    del res_v
    above = np.nan_to_num(cleaned["level_m"], nan=-np.inf) > station.levels.alarm_m
    excluded = steps_touched(times_ns, above, edges_v, tol)
    view = view_full.loc[~excluded].reset_index(drop=True)

    balance = _check_mass_balance(grid, station, source, validity)

    say("cutting episodes")
    episodes = cut_episodes(grid, min_steps)
    n_episodes = int(episodes["episode_id"].max()) + 1 if len(episodes) else 0
    if n_episodes == 0:
        raise DataError(_no_episode_message(source, grid, uncovered, min_steps, station))
    labels = split_episodes(episodes.groupby("episode_id").size().to_numpy(), split, seed, test_frac)
    episodes.insert(3, "split", labels[episodes["episode_id"].to_numpy()])
    summary: dict[str, Any] = episodes_summary(episodes)
    summary.update({"step_s": station.step_s, "min_steps": min_steps, "split": split, "seed": seed})
    summary["test_frac"] = test_frac

    starts, ends = valid_runs(grid["valid"].to_numpy())
    short = (ends - starts) < min_steps
    quality: dict[str, Any] = {
        "file": source.name,
        "format": source.kind,
        "delimiter": source.delimiter,
        "sheet": source.sheet,
        "encoding": table.encoding,
        "header_rows": {"count": source.skipped, "how": table.header_rows_how, "rows": table.header_rows},
        "records_read": records_read,
        "records_kept": int(order.size),
        "records_dropped": dropped,
        "out_of_order": out_of_order,
        "first": pd.Timestamp(int(times_ns[0]), tz="UTC").isoformat(),
        "last": pd.Timestamp(int(times_ns[-1]), tz="UTC").isoformat(),
        "timestamp": {"column": ts_col, **times.notes},
        "signals": {k: v.to_dict() for k, v in signal_quality.items()},
        "notes": notes,
        "validity_signals": validity,
        "pumps_out_of_service": out_of_service,
        "mass_balance": balance,
        "split_warnings": split_warnings(episodes, station, test_frac),
        "gaps": _gaps(times_ns, tol),
        "grid": {
            "step_s": station.step_s,
            "steps": len(grid),
            "valid": int(grid["valid"].sum()),
            "invalid": int((~grid["valid"]).sum()),
            "not_fully_covered": uncovered,
            "valid_in_short_stretches": int((ends - starts)[short].sum()),
            "short_stretches": int(short.sum()),
        },
        "view": {
            "step_s": view_step_s,
            "steps": len(view_full),
            "records_above_alarm": int(above.sum()),
            "alarm_m": station.levels.alarm_m,
            "steps_excluded_above_alarm": int(excluded.sum()),
            "steps_kept": len(view),
        },
        "episodes": summary,
    }

    say("writing")
    _write_atomically(out, overwrite, grid, view, episodes, quality, summary, protected)
    return IngestResult(
        out_dir=out, quality=quality, summary=summary, grid=grid, view=view, episodes=episodes
    )


def _handle_empty_signals(
    station: Station,
    mapped: MappedSignals,
    raw: dict[str, FloatArray],
    cleaned: dict[str, FloatArray],
    notes: dict[str, str],
) -> list[str]:
    """Decide what each signal read from the file means for validity; returns the validity signals.

    A pump whose power column holds no value at all is taken as offline for the whole file
    (power 0, frequency 0, online 0). An optional column with no value is treated as absent.
    """
    validity = list(mapped.present)
    for i in range(station.n_pumps):
        power, freq, online = station.pump_columns(i)
        if power in mapped.present and not np.isfinite(raw[power]).any():
            for name in (power, freq, online):
                cleaned[name] = np.zeros_like(cleaned[name])
                if name in validity:
                    validity.remove(name)
            notes[power] = (
                f"column {mapped.sources[power][0]!r} holds no value in {raw[power].size} records: "
                f"pump {station.pumps[i].name} taken as offline for the whole file"
            )
    required = set(required_signals(station))
    for name in list(validity):
        if name not in required and not np.isfinite(raw[name]).any():
            validity.remove(name)
            notes[name] = f"column {mapped.sources[name][0]!r} holds no value: treated as absent (NaN)"
    return validity


def _fill_offline_readings(
    station: Station, mapped: MappedSignals, cleaned: dict[str, FloatArray], notes: dict[str, str]
) -> None:
    """A pump recorded offline (maintenance) has no meaningful power or frequency: a missing or
    masked reading there is 0, so the step stays valid with the pump marked offline (DIGEST §5)."""
    for i in range(station.n_pumps):
        power, freq, online = station.pump_columns(i)
        if online not in mapped.present:
            continue
        off = cleaned[online] == 0.0
        for name in (power, freq):
            fill = off & np.isnan(cleaned[name])
            if name in mapped.present and fill.any():
                cleaned[name][fill] = 0.0
                notes[name] = (
                    f"{int(fill.sum())} records with no valid reading while the pump was offline: taken as 0"
                )


def _check_mass_balance(
    grid: pd.DataFrame, station: Station, source: Source, validity: list[str]
) -> dict[str, Any]:
    """Stop on a consistent unit factor between level, tank and flows, unless confirmed."""
    if not {"level_m", "inflow_m3h", "outflow_m3h"} <= set(validity):
        return {"checked": False, "reason": "level, inflow and outflow are not all in the export"}
    result = mass_balance(
        grid["level_m"].to_numpy(),
        grid["inflow_m3h"].to_numpy(),
        grid["outflow_m3h"].to_numpy(),
        grid["valid"].to_numpy(),
        station.step_s,
        station,
    )
    if "factor" not in result:
        return result
    factor = float(result["factor"])  # type: ignore[arg-type]
    ratio = float(result[str(result["ratio"])])  # type: ignore[arg-type]
    confirmed = station.scada.mass_balance_confirmed
    if confirmed is not None and abs(np.log(factor / confirmed)) < np.log(1.15):
        result["confirmed"] = True
        return result
    what = (
        f"the inflow volume is {ratio:.3g} x the outflow volume plus the change in storage"
        if result["ratio"] == "inflow_vs_outflow"
        else f"the change in stored volume (level x tank) is {ratio:.3g} x the net inflow volume"
    )
    raise DataError(
        f"{source.name}: mass balance over {result['pairs']} valid steps: {what}, a factor of "
        f"{factor:.4g}: {result['meaning']}. Fix the unit in scada.columns, or if the export is "
        f"right as mapped, confirm with scada.mass_balance_confirmed: {factor:.4g}"
    )


def _apply_out_of_service(
    station: Station,
    mapped: MappedSignals,
    cleaned: dict[str, FloatArray],
    validity: list[str],
    found: list[dict[str, Any]],
    notes: dict[str, str],
) -> None:
    """A pump marked ``available: false`` is offline throughout (online 0, power and
    frequency 0, not a validity signal), so later stages skip it. A pump found idle for the
    whole export but not marked is only reported: it may be a standby pump."""
    for f in found:
        if f["whole_export"] and not f["marked_unavailable"]:
            notes[f"{f['pump']}_idle"] = (
                f"pump {f['pump']} drew no power in any record; if it was out of service, mark it "
                f"`available: false` in the station file (the emulator cannot learn a pump that never ran)"
            )
    for i, pump in enumerate(station.pumps):
        if pump.available:
            continue
        power = station.pump_columns(i)[0]
        ran = bool(np.nan_to_num(cleaned[power], nan=0.0).max(initial=0.0) > 0)
        for name in station.pump_columns(i):
            cleaned[name] = np.zeros_like(cleaned[name])
            if name in validity:
                validity.remove(name)
        notes[power] = f"pump {pump.name} is marked available: false in the station file: offline throughout"
        if ran:
            notes[power] += " (its power column shows it running in some records: check the station file)"


def _no_episode_message(
    source: Source, grid: pd.DataFrame, uncovered: dict[str, int], min_steps: int, station: Station
) -> str:
    starts, ends = valid_runs(grid["valid"].to_numpy())
    longest = int((ends - starts).max()) if starts.size else 0
    worst = max(uncovered, key=lambda k: uncovered[k])
    return (
        f"{source.name}: no stretch of {min_steps} valid {station.step_s:g}-s steps (longest: {longest}); "
        f"{int(grid['valid'].sum())} of {len(grid)} steps are valid and {worst} leaves {uncovered[worst]} steps "
        f"uncovered. Lower --min-steps, raise scada.gap_tolerance_s, or check that signal"
    )


def _to_parquet(frame: pd.DataFrame, path: Path) -> None:
    # Dictionary encoding only pays for low-cardinality columns; on measured floats it costs
    # most of the write time for nothing.
    small = [str(c) for c in frame.columns if frame[c].dtype.kind not in "fM"]
    pq.write_table(pa.Table.from_pandas(frame, preserve_index=False), path, use_dictionary=small)


def _write_atomically(
    out: Path,
    overwrite: bool,
    grid: pd.DataFrame,
    view: pd.DataFrame,
    episodes: pd.DataFrame,
    quality: dict[str, Any],
    summary: dict[str, Any],
    protected: tuple[Path, ...] = (),
) -> None:
    out = out.absolute()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    with _terminate_as_exit():
        try:
            _write_into(tmp, out, overwrite, grid, view, episodes, quality, summary, protected)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def _remove_stale_temporaries(out: Path) -> None:
    """Temporary folders an interrupted ingest into ``out`` left behind (killed with -9)."""
    parent = out.absolute().parent
    if parent.is_dir():
        for stale in parent.glob(f".{out.name}.*.tmp"):
            # Only what this stage writes: parquet and json files, the marker, nothing else.
            if stale.is_dir() and all(f.suffix in (".parquet", ".json", "") for f in stale.iterdir()):
                shutil.rmtree(stale, ignore_errors=True)


@contextlib.contextmanager
def _terminate_as_exit() -> Iterator[None]:
    """SIGTERM (and SIGHUP) raise SystemExit while writing, so the temporary folder is removed."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def _exit(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)

    old = {sig: signal.signal(sig, _exit) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def _write_into(
    tmp: Path,
    out: Path,
    overwrite: bool,
    grid: pd.DataFrame,
    view: pd.DataFrame,
    episodes: pd.DataFrame,
    quality: dict[str, Any],
    summary: dict[str, Any],
    protected: tuple[Path, ...],
) -> None:
    _to_parquet(grid, tmp / GRID_FILE)
    _to_parquet(view, tmp / VIEW_FILE)
    _to_parquet(episodes, tmp / EPISODES_FILE)
    (tmp / QUALITY_JSON).write_text(json.dumps(quality, indent=2, allow_nan=False) + "\n")
    (tmp / EPISODES_JSON).write_text(json.dumps(summary, indent=2) + "\n")
    (tmp / MARKER_FILE).write_text(
        json.dumps({"written_by": "wetwell ingest", "file": quality["file"]}) + "\n"
    )
    if out.exists():
        _check_out_dir(out, overwrite, protected)
        old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old) if old.is_dir() else old.unlink()
    else:
        tmp.rename(out)
