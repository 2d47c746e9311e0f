"""The virtual station's history written the way a utility exports it.

The inverse of the ingest's column map: each canonical signal goes to the column and unit
that ``scada.columns`` names (a flow declared ``m3/15 min`` is written as the volume of the
15 min that start at the record's time), times in ``scada.timestamp.timezone`` without an
offset, a units row under the header when ``scada.header_rows`` is 1 or more, the sheet
``scada.sheet``. Like real meters (docs/FIELD facts), flows read a small negative zero offset
while every pump is off and a stopped drive reads a small negative frequency; values are
rounded as a historian prints them. Signals the map does not name (availability flags) are
not exported, as many utilities do not export them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from wetwell.config import Station
from wetwell.data.columns import signal_kind
from wetwell.errors import DataError
from wetwell.units import unit_factor, volume_per_interval

#: Zero offsets of the export's meters (FIELD: "flows read −0.03 instead of 0").
FLOW_ZERO_OFFSET_M3H = -0.03
FREQ_ZERO_OFFSET_HZ = -0.02
#: Decimals a historian prints, by quantity kind.
_DECIMALS = {"level": 3, "flow": 2, "power": 1, "frequency": 2, "state": 0}


def export_frame(history: pd.DataFrame, station: Station) -> tuple[pd.DataFrame, list[str]]:
    """The export's table and its units row, from a canonical SCADA record.

    ``history``: ``timestamp`` (UTC) and canonical columns [canonical units]. Returns the
    frame with the export's column names and units (timestamps local, naive, to the minute)
    and the unit of each column, in order.
    """
    scada = station.scada
    local = (
        pd.DatetimeIndex(history["timestamp"])
        .round("min")
        .tz_convert(scada.timestamp.timezone)
        .tz_localize(None)
    )
    t_s = local.asi8 / 1e9
    next_dt_s = np.append(np.diff(t_s), np.nan)
    all_off = np.ones(len(history), dtype=bool)
    for i in range(station.n_pumps):
        all_off &= history[station.pump_columns(i)[0]].to_numpy() <= 0
    data: dict[str, object] = {scada.timestamp.column: local}
    units: list[str] = [""]
    for name in station.canonical_columns:
        spec = scada.columns.get(name)
        if spec is None:
            continue
        kind = signal_kind(name)
        values = history[name].to_numpy(dtype=float).copy()
        if name == "outflow_m3h":
            values[all_off] = FLOW_ZERO_OFFSET_M3H
        if kind == "frequency":
            values[values <= 0] = FREQ_ZERO_OFFSET_HZ
        unit = spec.unit or ""
        per = volume_per_interval(unit) if kind == "flow" else None
        if per is not None:
            to_m3, interval_s = per
            seconds = np.full(values.size, interval_s) if interval_s is not None else next_dt_s
            values = values * seconds / 3600.0 / to_m3
        elif unit and kind != "state":
            values = values / unit_factor(kind, unit)
        data[spec.column] = np.round(values, _DECIMALS[kind])
        units.append(unit)
    return pd.DataFrame(data), units


def write_export(history: pd.DataFrame, station: Station, path: str | Path) -> Path:
    """Write ``history`` as the utility's Excel workbook (``.xlsx``), atomically.

    The sheet is ``scada.sheet`` (default ``Sheet1``); with ``scada.header_rows`` ≥ 1 a units
    row follows the header (further declared rows are left empty).
    """
    out = Path(path)
    if out.suffix.lower() != ".xlsx":
        raise DataError(f"{out}: a utility export is written as .xlsx")
    frame, units = export_frame(history, station)
    n_units = station.scada.header_rows or 0
    if n_units:
        head = pd.DataFrame([units] + [[""] * len(units)] * (n_units - 1), columns=frame.columns)
        frame = pd.concat([head.astype(object), frame.astype(object)], ignore_index=True)
    sheet = station.scada.sheet if isinstance(station.scada.sheet, str) else "Sheet1"
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp.xlsx")
    try:
        with pd.ExcelWriter(tmp, engine="openpyxl") as writer:
            frame.to_excel(writer, sheet_name=sheet, index=False)
        tmp.replace(out)
    finally:
        tmp.unlink(missing_ok=True)
    return out
