"""Ingest a utility's SCADA history: read, map, check, resample, cut into episodes, write.

``ingest(path, station, out_dir)`` runs the whole stage and writes the folder described in
``docs/architecture.md`` (grid, 4-min view, episodes, ``quality.json``, ``episodes.json``).
The folder is written under a temporary name and renamed at the end (``data/output.py``),
so a bad file — found while reading or late, by the mass balance — never leaves half an
output behind.

Memory: a large export (millions of records) is held once, as one float64 array per mapped
signal: columns are parsed and dropped one by one, records are reordered only when they are
out of order, masked in place, and each signal is resampled onto the view and then the grid
and released; grid, view and episodes are written row group by row group from those arrays.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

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
    QUALITY_JSON,
    TEST_FRAC,
    VIEW_FILE,
    SplitMethod,
    cap_runs,
    episodes_summary_of,
    min_steps_for,
    split_episodes,
    split_warnings_of,
    valid_runs,
)
from wetwell.data.output import check_out_dir, remove_stale_temporaries, staged, write_table
from wetwell.data.quality import (
    QualityRules,
    check_level_unit,
    clip_zero_offsets,
    mass_balance,
    pumps_out_of_service,
    quality_mask,
)
from wetwell.data.resample import VIEW_STEP_S, HoldGrid, grid_edges_ns, steps_touched
from wetwell.data.source import Source
from wetwell.data.tables import read_export, strip_header_rows
from wetwell.errors import ConfigError, DataError

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

#: Gaps listed one by one in quality.json (all are counted).
_MAX_GAPS_LISTED = 50
_NS = 1_000_000_000


@dataclass
class IngestResult:
    """What :func:`ingest` wrote to ``out_dir``; the frames are read from it when asked for."""

    out_dir: Path
    quality: dict[str, Any]
    summary: dict[str, Any]

    @cached_property
    def grid(self) -> pd.DataFrame:
        return pd.read_parquet(self.out_dir / GRID_FILE)

    @cached_property
    def view(self) -> pd.DataFrame:
        return pd.read_parquet(self.out_dir / VIEW_FILE)

    @cached_property
    def episodes(self) -> pd.DataFrame:
        return pd.read_parquet(self.out_dir / EPISODES_FILE)


# ---------------------------------------------------------------- reading


def read_table(path: str | Path, scada: ScadaMap | None = None) -> tuple[pd.DataFrame, Source]:
    """Read a SCADA export as it is (``wetwell.data.tables.read_export``; header rows kept)."""
    table = read_export(path, scada or ScadaMap())
    return table.frame, table.source


@dataclass
class _Records:
    """The export's records in time order, one float64 array per canonical signal."""

    source: Source
    times_ns: IntArray
    values: dict[str, FloatArray]
    unparsable: dict[str, BoolArray]
    mapped: MappedSignals
    #: File position of each record (None: the file was in order, nothing dropped).
    positions: IntArray | None
    records_read: int
    dropped: dict[str, int]
    out_of_order: int
    timestamp: dict[str, Any]
    header_rows: dict[str, Any]
    encoding: str | None


def _timestamp_column(frame: pd.DataFrame, station: Station, source: Source) -> str:
    wanted = station.scada.timestamp.column
    column = find_column(frame, wanted)
    if column is None:
        raise DataError(
            f"{source.name}: no timestamp column {wanted!r}; columns in the file: "
            f"{', '.join(map(str, frame.columns))}. Set scada.timestamp.column in the station file"
        )
    return column


def _read_records(path: str | Path, station: Station) -> _Records:
    """Read, map and order the export's records; duplicates and unplaceable times dropped, counted."""
    wanted = [station.scada.timestamp.column] + [
        spec.column if (spec := station.scada.columns.get(name)) is not None else name
        for name in station.canonical_columns
    ]
    table = read_export(path, station.scada, wanted)
    ts_col = _timestamp_column(table.frame, station, table.source)
    table = strip_header_rows(table, station.scada, ts_col, mapped_export_columns(table.frame, station))
    frame, source = table.frame, table.source
    header_rows = {"count": source.skipped, "how": table.header_rows_how, "rows": table.header_rows}
    units_row = table.header_rows[0] if table.header_rows else None
    encoding = table.encoding
    del table
    if len(frame) == 0:
        raise DataError(f"{source.name}: {source.skipped} header row(s) under the header and no records")
    times = parse_timestamps(frame[ts_col], station.scada.timestamp, source)
    mapped = map_columns(frame, station, source, units_row=units_row, consume=True)
    records_read = len(frame)
    del frame

    # Drop what cannot be placed in time, sort, resolve duplicate timestamps (keep the last
    # record written, as a historian's correction overwrites), counting each.
    keep = np.ones(records_read, dtype=bool)
    dropped: dict[str, int] = {}
    for reason, mask in times.dropped.items():
        dropped[reason] = int(mask.sum())
        keep &= ~mask
    n_kept = int(keep.sum())
    positions = np.flatnonzero(keep) if n_kept < records_read else None
    ns_file = times.utc_ns if positions is None else times.utc_ns[positions]
    back = np.diff(ns_file) < 0
    out_of_order = int(np.count_nonzero(back))
    del back
    if out_of_order:
        order = np.argsort(ns_file, kind="stable")
        positions = order if positions is None else positions[order]
        t_sorted = ns_file[order]
        del order
    else:
        t_sorted = ns_file
    del ns_file
    dup_time = np.zeros(t_sorted.size, dtype=bool)
    np.equal(t_sorted[1:], t_sorted[:-1], out=dup_time[:-1])  # a later record has the same time
    dropped["duplicate_exact"] = 0
    dropped["duplicate_conflicting"] = 0
    if dup_time.any():
        in_group = dup_time.copy()
        in_group[1:] |= dup_time[:-1]
        sorted_pos = np.flatnonzero(in_group)  # only the records that share a time are compared
        rows = sorted_pos if positions is None else positions[sorted_pos]
        group = pd.DataFrame({"_t": t_sorted[sorted_pos], **{k: v[rows] for k, v in mapped.values.items()}})
        dropped["duplicate_exact"] = int(group.duplicated(keep="last").sum())
        dropped["duplicate_conflicting"] = int(dup_time.sum()) - dropped["duplicate_exact"]
        kept = np.flatnonzero(~dup_time)
        positions = kept if positions is None else positions[kept]
        t_sorted = t_sorted[kept]
    del dup_time
    if t_sorted.size < 2:
        raise DataError(
            f"{source.name}: only {t_sorted.size} record(s) with a usable timestamp; nothing to resample"
        )
    values, unparsable = mapped.values, mapped.unparsable
    if positions is not None:  # reorder one signal at a time: one array of n records extra at most
        for name in values:
            values[name] = values[name][positions]
            unparsable[name] = unparsable[name][positions]
    return _Records(
        source=source,
        times_ns=np.ascontiguousarray(t_sorted),
        values=values,
        unparsable=unparsable,
        mapped=mapped,
        positions=positions,
        records_read=records_read,
        dropped=dropped,
        out_of_order=out_of_order,
        timestamp={"column": ts_col, **times.notes},
        header_rows=header_rows,
        encoding=encoding,
    )


# ---------------------------------------------------------------- the stage


def _gaps(times_ns: IntArray, tolerance_s: float) -> dict[str, Any]:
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


def _resample_onto(
    grid: HoldGrid,
    signals: dict[str, FloatArray],
    columns: list[str],
    validity: list[str],
    states: set[str],
    release: bool = False,
) -> tuple[dict[str, npt.NDArray[Any]], BoolArray, dict[str, int]]:
    """Each signal's step means on ``grid`` (states: 1 only for a whole step online, int8),
    ``valid`` (every validity signal covers the step in full) and the steps each leaves
    uncovered. ``release``: drop each record array from ``signals`` once resampled."""
    out: dict[str, npt.NDArray[Any]] = {}
    valid = np.ones(len(grid), dtype=bool)
    uncovered: dict[str, int] = {}
    for name in columns:
        mean, cov = grid.mean(signals[name])
        if release:
            del signals[name]
        full = grid.full(cov)
        del cov
        if name in validity:
            valid &= full
            uncovered[name] = int(full.size - np.count_nonzero(full))
        if name in states:
            out[name] = (full & (mean >= 1.0 - 1e-9)).astype(np.int8)
        else:
            out[name] = mean
        del mean, full
    return out, valid, uncovered


def ingest(
    path: str | Path,
    station: Station,
    out_dir: str | Path,
    *,
    min_steps: int | None = None,
    max_steps: int | None = None,
    split: SplitMethod = DEFAULT_SPLIT,
    seed: int = 0,
    test_frac: float = TEST_FRAC,
    view_step_s: float | None = None,
    rules: QualityRules | None = None,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = None,
    station_file: str | Path | None = None,
) -> IngestResult:
    """Ingest the SCADA export ``path`` for ``station`` into ``out_dir``.

    ``min_steps``: shortest episode [grid steps], default the paper's 200 steps of 2 min as a
    duration at the station's step (:func:`wetwell.data.episodes.min_steps_for`); ``max_steps``:
    longest episode [grid steps], longer valid stretches cut into near-equal episodes (default:
    none, the stretches between gaps as they are; at least 2 × ``min_steps``); ``split``:
    ``"chronological"`` (test after train, the default) or ``"random"`` (seeded by ``seed``);
    ``test_frac``: share of the steps put in test (whole episodes, docs/ingest.md §6);
    ``view_step_s`` [s]: step of the smoothed view for the outflow model (default: 240 s, or
    the control step when that is coarser); ``rules``: the quality thresholds (default
    :meth:`wetwell.data.quality.QualityRules.from_station`).
    Raises DataError (bad file) or ConfigError (bad column map); writes nothing then.
    """
    say = progress or (lambda _msg: None)
    rules = QualityRules.from_station(station) if rules is None else rules
    if min_steps is None:
        min_steps = min_steps_for(station.step_s)
    if max_steps is not None and max_steps < 2 * min_steps:
        raise ConfigError(
            f"--max-steps {max_steps}: an episode cut that short could fall below the shortest "
            f"episode ({min_steps} steps, --min-steps); give at least {2 * min_steps}"
        )
    if view_step_s is None:
        # The paper's 4-min view; a station whose step is coarser than 4 min views at its step.
        view_step_s = max(VIEW_STEP_S, station.step_s)
    out = Path(out_dir)
    protected = (Path(path),) + ((Path(station_file),) if station_file is not None else ())
    check_out_dir(out, overwrite, protected)
    remove_stale_temporaries(out)
    say("reading")
    rec = _read_records(path, station)
    source, times_ns, values, mapped = rec.source, rec.times_ns, rec.values, rec.mapped
    n = int(times_ns.size)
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
    file_positions = rec.positions if rec.positions is not None else np.arange(n)
    check_level_unit(values["level_m"], file_positions, station, source, mapped.sources["level_m"][1], rules)
    del file_positions
    offsets = clip_zero_offsets(values, station, station.scada.zero_offset_frac)
    has_value = {k: bool(np.isfinite(v).any()) for k, v in values.items()}
    for name in ("level_m", "inflow_m3h"):
        if name in mapped.present and not has_value[name]:
            column = mapped.sources[name][0]
            raise DataError(
                f"{source.name}: required signal {name} (column {column!r}) has no numeric value in "
                f"{n} records; check scada.columns.{name}.column"
            )
    times_s = (times_ns - times_ns[0]) / _NS
    cleaned, signal_quality = quality_mask(
        times_s, values, rec.unparsable, mapped.sources, station, rules, in_place=True
    )
    rec.unparsable.clear()
    values.clear()  # ``cleaned`` holds the same arrays; resampling releases them one by one
    for name, count in offsets.items():
        signal_quality[name].zero_offsets = count
    validity = _handle_empty_signals(station, mapped, has_value, n, cleaned, notes)
    _fill_offline_readings(station, mapped, cleaned, notes)
    out_of_service = pumps_out_of_service(times_s, cleaned, station, rules)
    del times_s
    _apply_out_of_service(station, mapped, cleaned, validity, out_of_service, notes)
    for name, note in notes.items():
        if name in signal_quality:
            signal_quality[name].note = note

    tol = station.scada.gap_tolerance_s
    columns = station.canonical_columns
    states = {station.pump_columns(i)[2] for i in range(station.n_pumps)}
    quality: dict[str, Any] = {
        "file": source.name,
        "format": source.kind,
        "delimiter": source.delimiter,
        "sheet": source.sheet,
        "encoding": rec.encoding,
        "header_rows": rec.header_rows,
        "records_read": rec.records_read,
        "records_kept": n,
        "records_dropped": rec.dropped,
        "out_of_order": rec.out_of_order,
        "first": pd.Timestamp(int(times_ns[0]), tz="UTC").isoformat(),
        "last": pd.Timestamp(int(times_ns[-1]), tz="UTC").isoformat(),
        "timestamp": rec.timestamp,
        "signals": {k: v.to_dict() for k, v in signal_quality.items()},
        "notes": notes,
        "validity_signals": validity,
        "pumps_out_of_service": out_of_service,
        "gaps": _gaps(times_ns, tol),
    }
    del rec, values

    with staged(out, overwrite, protected) as tmp:
        say("resampling: the view")
        # The view first, while every record is held; then the grid, releasing each signal's
        # records as it is resampled (the grid is the larger of the two at a 2-min step).
        edges_v = grid_edges_ns(int(times_ns[0]), int(times_ns[-1]), view_step_s)
        above = np.nan_to_num(cleaned["level_m"], nan=-np.inf) > station.levels.alarm_m
        excluded = steps_touched(times_ns, above, edges_v, tol)
        view_grid = HoldGrid(times_ns, view_step_s, tol, edges_v)
        del edges_v
        view, view_valid, _ = _resample_onto(view_grid, cleaned, columns, validity, states)
        view_ts = view_grid.timestamps_ns.view("datetime64[ns]")
        del view_grid
        kept_rows = np.flatnonzero(~excluded)
        write_table(
            tmp / VIEW_FILE, {"timestamp": view_ts, **view, "valid": view_valid}, excluded.size, kept_rows
        )
        quality["view"] = {
            "step_s": view_step_s,
            "steps": int(excluded.size),
            "records_above_alarm": int(above.sum()),
            "alarm_m": station.levels.alarm_m,
            "steps_excluded_above_alarm": int(excluded.sum()),
            "steps_kept": int(kept_rows.size),
        }
        del view, view_valid, view_ts, above, excluded, kept_rows

        say("resampling: the control grid")
        hold = HoldGrid(times_ns, station.step_s, tol)
        grid, valid, uncovered = _resample_onto(hold, cleaned, columns, validity, states, release=True)
        grid_ts = hold.timestamps_ns.view("datetime64[ns]")
        del hold, cleaned
        quality["mass_balance"] = _check_mass_balance(grid, valid, station, source, validity)

        say("cutting episodes")
        starts, ends = valid_runs(valid)
        short = (ends - starts) < min_steps
        if short.all():
            raise DataError(_no_episode_message(source, valid, uncovered, min_steps, station))
        ep_starts, ep_ends = cap_runs(starts[~short], ends[~short], max_steps)
        ep_lengths = ep_ends - ep_starts
        labels = split_episodes(ep_lengths, split, seed, test_frac)
        summary: dict[str, Any] = episodes_summary_of(ep_lengths, labels)
        summary.update(
            {
                "step_s": station.step_s,
                "min_steps": min_steps,
                "max_steps": max_steps,
                "split": split,
                "seed": seed,
            }
        )
        summary["test_frac"] = test_frac
        episode_id = np.repeat(np.arange(ep_lengths.size, dtype=np.int64), ep_lengths)
        step = np.arange(episode_id.size, dtype=np.int64)
        step -= np.repeat(np.cumsum(ep_lengths) - ep_lengths, ep_lengths)
        rows = np.repeat(ep_starts, ep_lengths) + step
        test = labels[episode_id] == "test"
        quality["split_warnings"] = split_warnings_of(
            test, lambda c: grid[c][rows], station, test_frac, min_steps=min_steps
        )
        quality["grid"] = {
            "step_s": station.step_s,
            "steps": int(valid.size),
            "valid": int(valid.sum()),
            "invalid": int((~valid).sum()),
            "not_fully_covered": uncovered,
            "valid_in_short_stretches": int((ends - starts)[short].sum()),
            "short_stretches": int(short.sum()),
        }
        quality["episodes"] = summary
        order = ["mass_balance", "split_warnings", "gaps", "grid", "view", "episodes"]
        quality = {**{k: v for k, v in quality.items() if k not in order}, **{k: quality[k] for k in order}}

        say("writing")
        write_table(tmp / GRID_FILE, {"timestamp": grid_ts, **grid, "valid": valid}, valid.size)
        write_table(
            tmp / EPISODES_FILE,
            {
                "episode_id": lambda part: episode_id[part],
                "step": lambda part: step[part],
                "timestamp": grid_ts,
                "split": lambda part: labels[episode_id[part]],
                **grid,
            },
            valid.size,
            rows,
        )
        (tmp / QUALITY_JSON).write_text(json.dumps(quality, indent=2, allow_nan=False) + "\n")
        (tmp / EPISODES_JSON).write_text(json.dumps(summary, indent=2) + "\n")
        (tmp / MARKER_FILE).write_text(
            json.dumps({"written_by": "wetwell ingest", "file": quality["file"]}) + "\n"
        )
    return IngestResult(out_dir=out, quality=quality, summary=summary)


def _handle_empty_signals(
    station: Station,
    mapped: MappedSignals,
    has_value: dict[str, bool],
    n_records: int,
    cleaned: dict[str, FloatArray],
    notes: dict[str, str],
) -> list[str]:
    """Decide what each signal read from the file means for validity; returns the validity signals.

    A pump whose power column holds no value at all is taken as offline for the whole file
    (power 0, frequency 0, online 0). An optional column with no value is treated as absent.
    ``has_value``: whether each signal held a finite value as read (before masking).
    """
    validity = list(mapped.present)
    for i in range(station.n_pumps):
        power, freq, online = station.pump_columns(i)
        if power in mapped.present and not has_value[power]:
            for name in (power, freq, online):
                cleaned[name] = np.zeros_like(cleaned[name])
                if name in validity:
                    validity.remove(name)
            notes[power] = (
                f"column {mapped.sources[power][0]!r} holds no value in {n_records} records: "
                f"pump {station.pumps[i].name} taken as offline for the whole file"
            )
    required = set(required_signals(station))
    for name in list(validity):
        if name not in required and not has_value[name]:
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
    grid: dict[str, npt.NDArray[Any]], valid: BoolArray, station: Station, source: Source, validity: list[str]
) -> dict[str, Any]:
    """Stop on a consistent unit factor between level, tank and flows, unless confirmed."""
    if not {"level_m", "inflow_m3h", "outflow_m3h"} <= set(validity):
        return {"checked": False, "reason": "level, inflow and outflow are not all in the export"}
    result = mass_balance(
        grid["level_m"],
        grid["inflow_m3h"],
        grid["outflow_m3h"],
        valid,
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
    source: Source, valid: BoolArray, uncovered: dict[str, int], min_steps: int, station: Station
) -> str:
    starts, ends = valid_runs(valid)
    longest = int((ends - starts).max()) if starts.size else 0
    worst = max(uncovered, key=lambda k: uncovered[k])
    return (
        f"{source.name}: no stretch of {min_steps} valid {station.step_s:g}-s steps (longest: {longest}); "
        f"{int(valid.sum())} of {valid.size} steps are valid and {worst} leaves {uncovered[worst]} steps "
        f"uncovered. Lower --min-steps, raise scada.gap_tolerance_s, or check that signal"
    )
