"""From a utility's columns to the canonical signals: names, units, numbers, on/off, time.

The station file's ``scada`` section says which export column holds each canonical signal
and in which unit (``scada.columns``), and how the timestamp is written (``scada.timestamp``).
A canonical name that is not mapped is looked up under its own name, in canonical units —
so the virtual station's output needs no map at all.

Required signals: ``level_m``, ``inflow_m3h`` and each pump's ``pumpN_power_kw``. The others
(outflow, frequency, online) are optional: a missing one is filled (NaN, or "online" for an
availability flag) and the report says so.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import pandas as pd

from wetwell.config import Station, TimestampColumn
from wetwell.data.source import Source, escape
from wetwell.data.tables import NumberFormat, file_decimal_mark, number_format
from wetwell.errors import ConfigError, DataError
from wetwell.units import unit_factor, volume_per_interval

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]

#: Text that an on/off column may hold, by meaning (compared lower-case, stripped).
ON_WORDS = frozenset({"1", "1.0", "on", "true", "t", "yes", "y", "run", "running", "online", "available"})
OFF_WORDS = frozenset(
    {"0", "0.0", "off", "false", "f", "no", "n", "stop", "stopped", "offline", "unavailable"}
)
_EMPTY_WORDS = frozenset({"", "nan", "na", "n/a", "null", "none", "-"})

#: Above this share of non-empty cells that are text, a numeric column is a mapping error,
#: not a few "Comm Fail" / "Bad" cells to mask.
MAX_TEXT_SHARE = 0.5

_TZ_SUFFIX = re.compile(r"(?:Z|[+-]\d\d:?\d\d)$", re.IGNORECASE)


def signal_kind(name: str) -> str:
    """Quantity kind of a canonical name: ``flow``, ``level``, ``power``, ``frequency`` or ``state``."""
    for suffix, kind in (("_m3h", "flow"), ("_kw", "power"), ("_hz", "frequency"), ("_online", "state")):
        if name.endswith(suffix):
            return kind
    if name.endswith("_m"):
        return "level"
    raise ValueError(f"{name!r} is not a canonical signal name")


def required_signals(station: Station) -> list[str]:
    """Signals without which a file cannot be ingested: the intake (the forecasts need only it);
    a signal mapped under ``scada.columns`` must be found too (a typo in the map is no partial export)."""
    return ["inflow_m3h", *sorted(station.scada.columns)]


@dataclass
class MappedSignals:
    """Canonical signals in file order, in canonical units.

    ``values[name]`` is a float array (NaN where the cell was empty or not a number);
    ``unparsable[name]`` marks cells that held text that is not a value; ``present`` lists
    signals read from the file (the others were filled); ``sources[name]`` is
    ``(export column, unit)``; ``notes`` say what was filled or assumed, for the report.
    """

    values: dict[str, FloatArray]
    unparsable: dict[str, BoolArray]
    present: list[str]
    sources: dict[str, tuple[str | None, str]]
    notes: dict[str, str] = field(default_factory=dict)
    #: Flows given as a volume of each record's own interval: signal → factor to m³; converted
    #: to m³/h by :func:`per_record_volumes_to_m3h` once the records are in time order.
    per_record_m3: dict[str, float] = field(default_factory=dict)
    #: Number format read from each text column (decimal mark, thousands separator).
    formats: dict[str, dict[str, str | None]] = field(default_factory=dict)


def _canonical_unit(kind: str) -> str:
    return {"flow": "m3/h", "level": "m", "power": "kW", "frequency": "Hz", "state": "0/1"}[kind]


def find_column(frame: pd.DataFrame, wanted: str) -> str | None:
    if wanted in frame.columns:
        return wanted
    # Exports often pad headers or change case; accept that only when it is unambiguous.
    folded = [c for c in frame.columns if str(c).strip().lower() == wanted.strip().lower()]
    return str(folded[0]) if len(folded) == 1 else None


def mapped_export_columns(frame: pd.DataFrame, station: Station) -> list[str]:
    """The export's columns that the map (or a canonical name) points at."""
    out = []
    for name in station.canonical_columns:
        spec = station.scada.columns.get(name)
        column = find_column(frame, spec.column if spec is not None else name)
        if column is not None:
            out.append(column)
    return out


def _unit_key(unit: str) -> str:
    return unit.strip().lower().replace("³", "3").replace(" ", "").replace("per", "/")


def _flow_factor(name: str, unit: str) -> tuple[float, float | None]:
    """``(factor to m³/h, factor to m³ of a per-record volume or None)`` of a flow unit."""
    per = volume_per_interval(unit)
    if per is None:
        try:
            return unit_factor("flow", unit), None
        except KeyError as err:
            raise ConfigError(
                f"scada.columns.{name}.unit = {escape(repr(unit))}: {err.args[0]}, or a volume per "
                f"interval: m3/15 min, l/5 min, m3 per record"
            ) from None
    to_m3, interval_s = per
    if interval_s is None:
        return 1.0, to_m3
    return to_m3 * 3600.0 / interval_s, None


def map_columns(
    frame: pd.DataFrame,
    station: Station,
    source: Source,
    units_row: list[str] | None = None,
    consume: bool = False,
) -> MappedSignals:
    """Map an export's columns to the canonical signals of ``station`` (file order kept).

    ``units_row``: the first row under the header (as text, one cell per column) when it is
    not a record; a unit written there is used where the map gives none, and must agree with
    the map where it gives one. Raises ConfigError for a column map that names unknown
    signals or units or disagrees with the units row, DataError for a required signal that is
    absent or a column that is mostly text. ``consume``: drop each column from ``frame`` once
    it is parsed (a large export then holds one copy of its values, not two).
    """
    canonical = station.canonical_columns
    unknown = sorted(set(station.scada.columns) - set(canonical))
    if unknown:
        raise ConfigError(
            f"scada.columns: {', '.join(unknown)} not signals of station {station.name!r} "
            f"({station.n_pumps} pumps); canonical names are {', '.join(canonical)}"
        )
    required = set(required_signals(station))
    n = len(frame)
    mapped = MappedSignals(values={}, unparsable={}, present=[], sources={})
    position = {str(c): i for i, c in enumerate(frame.columns)}
    decimal = file_decimal_mark(frame, mapped_export_columns(frame, station), source.delimiter)
    readers: dict[str, int] = {}  # export column → signals still to read it (for ``consume``)
    for name in canonical:
        spec = station.scada.columns.get(name)
        found = find_column(frame, spec.column if spec is not None else name)
        if found is not None:
            readers[found] = readers.get(found, 0) + 1
    for name in canonical:
        kind = signal_kind(name)
        spec = station.scada.columns.get(name)
        wanted = spec.column if spec is not None else name
        declared = spec.unit if spec is not None and spec.unit else None
        column = find_column(frame, wanted)
        written = None
        if column is not None and units_row is not None:
            cell = units_row[position[column]].strip()
            written = cell if cell and cell.lower() not in ("nan", "none") else None
        if written is not None and kind != "state":
            known = volume_per_interval(written) is not None if kind == "flow" else False
            try:
                unit_factor(kind, written)
                known = True
            except KeyError:
                pass
            if known and declared is not None and _unit_key(written) != _unit_key(declared):
                raise ConfigError(
                    f"scada.columns.{name}.unit = {escape(repr(declared))}, but the units row of "
                    f"{source.name} says {escape(repr(written))} for column {escape(column or '')!r}; "
                    f"correct the station file (or the export) so they agree"
                )
            if known and declared is None:
                declared = written
                mapped.notes[f"{name}_unit"] = f"unit {escape(written)!r} read from the units row"
        unit = declared or _canonical_unit(kind)
        factor = 1.0
        per_record = None
        if kind == "flow":
            factor, per_record = _flow_factor(name, unit)
        elif kind != "state":
            try:
                factor = unit_factor(kind, unit)
            except KeyError as err:
                raise ConfigError(
                    f"scada.columns.{name}.unit = {escape(repr(unit))}: {err.args[0]}"
                ) from None
        if column is None:
            if name in required:
                why = "mapped under scada.columns" if name in station.scada.columns else "required"
                raise DataError(
                    f"{source.name}: {why} signal {name} not found: no column {escape(repr(wanted))}. "
                    f"Columns in the file: {', '.join(escape(str(c)) for c in frame.attrs.get('header', frame.columns))}. "
                    f"Map it in the station file: scada.columns.{name}: {{column: <name in the export>, "
                    f"unit: {_canonical_unit(kind)}}}"
                )
            mapped.sources[name] = (None, unit)
            if kind == "state":
                mapped.values[name] = np.ones(n)
                mapped.notes[name] = (
                    f"no column {escape(repr(wanted))}: the pump is assumed online throughout"
                )
            else:
                mapped.values[name] = np.full(n, np.nan)
                mapped.notes[name] = f"no column {escape(repr(wanted))}: filled with NaN (a partial export)"
            mapped.unparsable[name] = np.zeros(n, dtype=bool)
            continue
        if kind == "state":
            values, bad = parse_on_off(frame[column])
        else:
            fmt = None
            if frame[column].dtype == object or isinstance(frame[column].dtype, pd.StringDtype):
                text = frame[column].astype("string").str.strip().str.replace(" ", "", regex=False)
                fmt = number_format(text, column, decimal, source)
                mapped.formats[name] = {"decimal": fmt.decimal, "thousands": fmt.thousands}
            values, bad = parse_numeric(frame[column], fmt)
            if factor != 1.0:
                values = values * factor
            if per_record is not None:
                mapped.per_record_m3[name] = per_record
        if not values.flags.writeable:  # a view of the frame's (copy-on-write) buffer
            values = values.copy()
        _check_text_share(name, column, frame[column], bad, source)
        readers[column] -= 1
        if consume and readers[column] == 0:
            del frame[column]
        mapped.values[name] = values
        mapped.unparsable[name] = bad
        mapped.present.append(name)
        mapped.sources[name] = (column, unit)
    return mapped


def _check_text_share(name: str, column: str, raw: pd.Series, bad: BoolArray, source: Source) -> None:
    n_bad = int(bad.sum())
    if n_bad == 0:
        return
    non_empty = int(np.count_nonzero(~_empty_cells(raw)))
    if n_bad > MAX_TEXT_SHARE * max(non_empty, 1):
        positions = np.flatnonzero(bad)
        examples = ", ".join(repr(str(v)) for v in pd.unique(raw.to_numpy()[positions])[:3])
        raise DataError(
            f"{name}: column {column!r} holds text, not numbers, in {n_bad} of {non_empty} cells "
            f"(e.g. {examples}) at {source.where(positions)}; check that the column map points at "
            f"the right column (scada.columns.{name}.column) and that the file's decimal mark is '.' "
            f"or ',' consistently"
        )


def _empty_cells(raw: pd.Series) -> BoolArray:
    if raw.dtype.kind in "biufcM":
        return np.asarray(raw.isna().to_numpy(), dtype=bool)
    text = raw.astype("string").str.strip().str.lower()
    return np.asarray((text.isna() | text.isin(_EMPTY_WORDS)).to_numpy(), dtype=bool)


def parse_numeric(raw: pd.Series, fmt: NumberFormat | None = None) -> tuple[FloatArray, BoolArray]:
    """Numbers from a column that may hold text: ``(values, unparsable)``.

    Empty cells become NaN (missing); cells with text that is not a number become NaN and are
    flagged ``unparsable``. ``fmt``: the column's decimal mark and thousands separator
    (:func:`wetwell.data.tables.number_format`); without it a decimal comma (``6,02``) is
    accepted. ``inf`` and values beyond float range (``1e309``) stay ±inf (the quality check
    counts them out of range).
    """
    if raw.dtype == bool:
        return raw.to_numpy(dtype=float), np.zeros(len(raw), dtype=bool)
    if raw.dtype.kind in "iuf":
        return raw.to_numpy(dtype=float, na_value=np.nan), np.zeros(len(raw), dtype=bool)
    text = raw.astype("string").str.strip()
    if fmt is not None:
        text = text.str.replace(" ", "", regex=False)
        if fmt.thousands is not None:
            text = text.str.replace(fmt.thousands, "", regex=False)
        if fmt.decimal != ".":
            text = text.str.replace(fmt.decimal, ".", regex=False)
    values = pd.to_numeric(text, errors="coerce")
    retry = values.isna() & text.str.contains(",", regex=False).fillna(False)
    if bool(retry.any()):
        values = values.where(
            ~retry, pd.to_numeric(text[retry].str.replace(",", ".", regex=False), errors="coerce")
        )
    out = values.to_numpy(dtype=float, na_value=np.nan)
    bad = np.isnan(out) & ~_empty_cells(raw)
    return out, bad


def per_record_volumes_to_m3h(
    times_ns: npt.NDArray[np.int64], volume_m3: FloatArray, gap_tolerance_s: float
) -> FloatArray:
    """Volumes of each record's own interval [m³] → flows [m³/h].

    Record ``i`` (sorted ``times_ns``) holds the volume of ``[t_i, t_{i+1})``, the interval
    the zero-order hold gives it; the last record, and a record followed by a gap longer than
    ``gap_tolerance_s``, have no known interval: NaN.
    """
    dt_s = np.diff(times_ns) / 1e9
    out = np.full(volume_m3.shape, np.nan)
    ok = dt_s <= gap_tolerance_s
    out[:-1][ok] = volume_m3[:-1][ok] * 3600.0 / dt_s[ok]
    return out


def parse_on_off(raw: pd.Series) -> tuple[FloatArray, BoolArray]:
    """0/1 from numbers, booleans or words (on/off, true/false, running/stopped …).

    Numbers other than 0/1 are kept as they are (the quality check counts them out of range);
    words that mean neither are flagged ``unparsable``.
    """
    if raw.dtype == bool or raw.dtype.kind in "iuf":
        return parse_numeric(raw)
    text = raw.astype("string").str.strip().str.lower()
    out = pd.to_numeric(text, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    is_on = text.isin(ON_WORDS).to_numpy(dtype=bool, na_value=False)
    is_off = text.isin(OFF_WORDS).to_numpy(dtype=bool, na_value=False)
    out[is_on] = 1.0
    out[is_off] = 0.0
    bad = np.isnan(out) & ~_empty_cells(raw)
    return out, bad


# ---------------------------------------------------------------- time


@dataclass(frozen=True)
class ParsedTimes:
    """UTC timestamps [ns since epoch] in file order; ``dropped`` marks records whose local time
    could not be placed (ambiguous or non-existent around a DST change), by reason."""

    utc_ns: npt.NDArray[np.int64]
    dropped: dict[str, BoolArray]
    notes: dict[str, str]


def parse_timestamps(raw: pd.Series, spec: TimestampColumn, source: Source) -> ParsedTimes:
    """Parse the timestamp column to UTC.

    Text with an offset (``Z``, ``+01:00``) or tz-aware values are converted to UTC. Naive
    times are local to ``spec.timezone``: the repeated hour when clocks go back is resolved
    from the file order (first pass summer time, second pass winter time); if the order does
    not allow that, those records are dropped and counted. Local times that do not exist
    (clocks go forward) are dropped and counted.
    """
    column = spec.column
    n = len(raw)
    if raw.dtype.kind in "iufb":
        example = raw.dropna().iloc[0] if raw.notna().any() else None
        raise DataError(
            f"{source.name}: timestamp column {column!r} holds numbers (e.g. {example!r}), not dates; "
            f"export it as ISO 8601 text (2014-01-31T10:02:00) or set scada.timestamp.format"
        )
    if raw.dtype == object and pd.api.types.infer_dtype(raw, skipna=True) in ("datetime", "datetime64"):
        raw = pd.Series(pd.to_datetime(raw, errors="coerce"))  # Excel date cells under a units row
    if isinstance(raw.dtype, pd.DatetimeTZDtype) or raw.dtype.kind == "M":
        parsed = pd.Series(pd.DatetimeIndex(raw))
        tz_aware = isinstance(parsed.dtype, pd.DatetimeTZDtype)
        failed = parsed.isna().to_numpy()
    else:
        text = raw.astype("string").str.strip()
        has_tz = np.zeros(n, dtype=bool)
        if spec.format is not None:
            parsed = pd.to_datetime(text, format=spec.format, errors="coerce")
            tz_aware = isinstance(parsed.dtype, pd.DatetimeTZDtype)
        else:
            has_tz = text.str.contains(_TZ_SUFFIX).to_numpy(dtype=bool, na_value=False)
            tz_aware = bool(has_tz.any())
            parsed = pd.to_datetime(text, format="ISO8601", errors="coerce", utc=tz_aware)
        failed = parsed.isna().to_numpy()
        if failed.any():
            positions = np.flatnonzero(failed)
            examples = ", ".join(repr(str(v)) for v in pd.unique(raw.to_numpy()[positions])[:3])
            hint = (
                "check scada.timestamp.format against these values"
                if spec.format is not None
                else "they are not ISO 8601; set scada.timestamp.format, e.g. '%d/%m/%Y %H:%M:%S'"
            )
            raise DataError(
                f"{source.name}: {failed.sum()} timestamps in column {column!r} do not parse "
                f"(e.g. {examples}) at {source.where(positions)}; {hint}"
            )
        mixed = tz_aware & ~has_tz & ~failed if spec.format is None else has_tz
        if mixed.any():
            positions = np.flatnonzero(mixed)
            raise DataError(
                f"{source.name}: timestamp column {column!r} mixes times with a UTC offset and times "
                f"without one (e.g. {text.iloc[positions[0]]!r} at {source.where(positions)}); export "
                f"all times in one form"
            )
    if failed.any():
        positions = np.flatnonzero(failed)
        raise DataError(
            f"{source.name}: {failed.sum()} empty timestamps in column {column!r} at "
            f"{source.where(positions)}; remove those records or fill their time"
        )
    index = pd.DatetimeIndex(parsed)
    dropped: dict[str, BoolArray] = {}
    notes: dict[str, str] = {}
    if tz_aware:
        utc = index.tz_convert("UTC")
    else:
        utc, dropped, notes = _localize(index, spec.timezone, source)
    ns = utc.as_unit("ns").asi8.copy()
    for mask in dropped.values():
        ns[mask] = np.iinfo(np.int64).min
    assert ns.shape == (n,)
    return ParsedTimes(utc_ns=ns, dropped=dropped, notes=notes)


def _localize(
    index: pd.DatetimeIndex, timezone: str, source: Source
) -> tuple[pd.DatetimeIndex, dict[str, BoolArray], dict[str, str]]:
    if timezone.upper() == "UTC":
        return index.tz_localize("UTC"), {}, {}
    try:
        unplaced = index.tz_localize(timezone, ambiguous="NaT", nonexistent="NaT").isna()
    except Exception as err:  # unknown zone names come back as several exception types
        raise ConfigError(f"scada.timestamp.timezone = {timezone!r}: {err}") from None
    is_ambiguous = np.asarray(
        index.tz_localize(timezone, ambiguous="NaT", nonexistent="shift_forward").isna(), dtype=bool
    )
    is_nonexistent = np.asarray(unplaced, dtype=bool) & ~is_ambiguous
    notes: dict[str, str] = {"timezone": f"naive times read as {timezone}"}
    dropped: dict[str, BoolArray] = {}
    placeable = ~is_nonexistent
    local = index[placeable]
    try:
        utc_ok = local.tz_localize(timezone, ambiguous="infer").tz_convert("UTC")
        if is_ambiguous.any():
            notes["dst_ambiguous"] = (
                f"{int(is_ambiguous.sum())} records in the repeated hour(s) of a DST change placed from the file order"
            )
    except ValueError:
        utc_ok = local.tz_localize(timezone, ambiguous="NaT").tz_convert("UTC")
        dropped["dst_ambiguous"] = is_ambiguous.copy()
        notes["dst_ambiguous"] = (
            f"{int(is_ambiguous.sum())} records in the repeated hour of a DST change could not be placed "
            f"(the file is not in time order there): dropped. Export in UTC to keep them."
        )
    if is_nonexistent.any():
        dropped["dst_nonexistent"] = is_nonexistent
        notes["dst_nonexistent"] = (
            f"{int(is_nonexistent.sum())} records at local times that do not exist in {timezone} "
            f"(clocks went forward) at {source.where(np.flatnonzero(is_nonexistent))}: dropped. If the "
            f"logger ignores DST, set scada.timestamp.timezone to a fixed offset such as Etc/GMT-1"
        )
    out = np.full(len(index), np.datetime64("NaT"), dtype="datetime64[ns]")
    out[placeable] = utc_ok.tz_localize(None).as_unit("ns").to_numpy()
    return pd.DatetimeIndex(out).tz_localize("UTC"), dropped, notes
