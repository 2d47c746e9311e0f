"""Reading a utility's export as a table: Excel, CSV in its local dialects, Parquet.

* Excel ``.xlsx``/``.xlsm`` and Excel 97-2003 ``.xls`` (pandas with calamine), the sheet
  ``scada.sheet`` (name or index).
* CSV with ``, ; tab |`` between fields, UTF-8 (with or without BOM), UTF-16 (with BOM),
  Windows/Latin-1; CRLF or LF. A file not delimited by ``,`` is read as text and its numbers
  parsed here, so ``6.374`` in a decimal-comma file is not taken for 6.374 by the reader. A
  ``,``-delimited UTF-8 file is streamed by pyarrow, the mapped columns only, into one float64
  array each (:func:`_read_csv_arrow`): a 5 M-record export is held once.
* Rows under the header that are not records (a units row, tag names): ``scada.header_rows``,
  or detected (the timestamp cell is not a time and the numeric columns hold text) and reported.
* Number formats per column (:func:`number_format`): decimal mark and thousands separator from
  the column's own cells, then the file's; a column whose cells fit both readings is refused.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wetwell.config import ScadaMap
from wetwell.data.source import Source, escape
from wetwell.errors import ConfigError, DataError

_SNIFF_BYTES = 64 * 1024
_DELIMITERS = ",;\t|"
_EXCEL_SUFFIXES = (".xlsx", ".xlsm", ".xls")
#: The first bytes of an OLE2 compound file: an Excel 97-2003 workbook (.xls).
_OLE2_MAGIC = b"\xd0\xcf\x11\xe0\xa1\xb1\x1a\xe1"

#: One separator between digit groups: ``6.374``, ``-12,5``, ``1.234.567,8`` (sign, groups, fraction).
_NUMBER = re.compile(r"^[+-]?\d[\d.,]*$")


@dataclass
class Table:
    """An export read as it is, with what the reader found on the way."""

    frame: pd.DataFrame
    source: Source
    header_rows: list[list[str]] = field(default_factory=list)
    header_rows_how: str = "none"  # "declared", "detected" or "none"
    encoding: str | None = None


def _detect_encoding(head: bytes) -> str:
    if head[:2] in (b"\xff\xfe", b"\xfe\xff"):
        return "utf-16"
    if head[:3] == b"\xef\xbb\xbf":
        return "utf-8-sig"
    try:
        head.decode("utf-8")
        return "utf-8"
    except UnicodeDecodeError as err:
        if err.start > len(head) - 4:  # a multi-byte character cut by the sniff window
            return "utf-8"
        return "latin-1"  # Windows exports (cp1252 / latin-1) are common among utilities


def read_export(path: str | Path, scada: ScadaMap, wanted: list[str] | None = None) -> Table:
    """Read the export ``path`` as a table (header rows kept; :func:`strip_header_rows`).

    ``wanted``: the timestamp column, then the columns the map looks for (matched as
    :func:`wetwell.data.columns.find_column` does); a
    ``,``-delimited UTF-8 CSV is then read by pyarrow's reader, those columns only, numbers
    typed as float64 and ISO times as timestamps — a fraction of the memory of reading every
    column as text. A file that does not fit that (text in a number column, a units row) is
    read by pandas as it is.

    Raises DataError for a missing, empty, binary or non-tabular file, an unknown sheet, or
    declared header rows that hold records; each message names the file and the fix.
    """
    p = Path(path)
    name = escape(str(path))
    if not p.is_file():
        raise DataError(f"{name}: file not found")
    if p.stat().st_size == 0:
        raise DataError(f"{name}: the file is empty (0 bytes); export the history again")
    with p.open("rb") as fh:
        head = fh.read(_SNIFF_BYTES)
    suffix = p.suffix.lower()
    if head[:4] == b"PAR1" or suffix in (".parquet", ".pq"):
        table = _read_parquet(p, name)
    elif head[:4] == b"PK\x03\x04" or head[:8] == _OLE2_MAGIC or suffix in _EXCEL_SUFFIXES:
        table = _read_excel(p, name, scada.sheet, "xls" if head[:8] == _OLE2_MAGIC else "xlsx")
    else:
        table = _read_csv(p, name, head, wanted)
    if len(table.frame) == 0:
        raise DataError(
            f"{name}: a header ({', '.join(escape(str(c)) for c in table.frame.columns)}) but no records"
        )
    return table


def _read_parquet(p: Path, name: str) -> Table:
    try:
        frame = pd.read_parquet(p)
    except Exception as err:  # pyarrow raises several types for a damaged file
        raise DataError(
            f"{name}: not a readable Parquet table ({escape(str(err))}); export it again"
        ) from None
    if isinstance(frame.index, pd.DatetimeIndex) or frame.index.name is not None:
        frame = frame.reset_index()
    return Table(frame=frame, source=Source(name=name, kind="parquet"))


def _read_excel(p: Path, name: str, sheet: str | int | None, kind: str) -> Table:
    """A workbook's sheet, read by calamine (Rust; .xlsx, .xlsm and Excel 97-2003 .xls alike)."""
    try:
        book = pd.ExcelFile(p, engine="calamine")
    except Exception as err:  # a zip that is not a workbook, a damaged or encrypted file
        raise DataError(
            f"{name}: not a readable Excel workbook ({escape(str(err))}); save it again as .xlsx or CSV"
        ) from None
    with book:
        sheets = [str(s) for s in book.sheet_names]
        wanted: str | int = 0 if sheet is None else sheet
        if (
            isinstance(wanted, str)
            and wanted not in sheets
            or isinstance(wanted, int)
            and wanted >= len(sheets)
        ):
            raise ConfigError(
                f"scada.sheet = {escape(repr(wanted))}: {name} has no such sheet; its sheets are "
                f"{', '.join(escape(repr(s)) for s in sheets)}"
            )
        frame = pd.read_excel(book, sheet_name=wanted)
    label = sheets[wanted] if isinstance(wanted, int) else wanted
    return Table(frame=frame, source=Source(name=name, kind=kind, sheet=label))


def _count_lines(p: Path) -> int:
    """Line breaks in the file (+1 for a last line without one): at least its number of rows + 1."""
    count, last = 0, b"\n"
    with p.open("rb") as fh:
        while chunk := fh.read(1 << 24):
            count += chunk.count(b"\n")
            last = chunk[-1:]
    return count + (last != b"\n")


def _read_csv_arrow(p: Path, delimiter: str, header: list[str], wanted: list[str]) -> pd.DataFrame | None:
    """The columns of ``header`` that ``wanted`` names, read by pyarrow; None if it cannot.

    The file is streamed block by block and each column gathered as one NumPy array: value
    columns as float64 (declared, so a column of zeros in the first block cannot be typed
    int64 and then fail), the timestamp as arrow infers it (ISO text becomes typed times).
    Peak memory is one copy of the mapped columns plus a block; arrow's pool (which keeps
    what it frees) never holds the whole file. Text in a value column, or a timestamp that
    changes form, returns None: the pandas path then reads the file and counts every cell.
    """
    import pyarrow as pa
    import pyarrow.csv as pcsv

    folded = {w.strip().lower() for w in wanted}
    keep = [c for c in header if c in wanted or c.strip().lower() in folded]
    time_column = wanted[0].strip().lower()
    times = [c for c in keep if c.strip().lower() == time_column]
    if len(set(keep)) != len(keep) or len(times) != 1:
        return None  # a missing timestamp: the pandas path reads every column for the message
    types = {c: pa.float64() for c in keep if c != times[0]}
    # Each column is filled into one array sized by the file's line count (an upper bound on
    # its records): no list of per-block pieces that the allocator would keep after joining.
    n_max = _count_lines(p)
    data: dict[str, Any] = {c: np.empty(n_max) for c in types}
    time_type: pa.DataType | None = None
    n = 0
    try:
        reader = pcsv.open_csv(
            p,
            parse_options=pcsv.ParseOptions(delimiter=delimiter),
            convert_options=pcsv.ConvertOptions(
                include_columns=keep, column_types=types, strings_can_be_null=True
            ),
        )
        for batch in reader:
            rows = slice(n, n + batch.num_rows)
            for name, column in zip(batch.schema.names, batch.columns, strict=True):
                if name != times[0]:
                    data[name][rows] = column.to_numpy(zero_copy_only=False)
                    continue
                if time_type is None:
                    time_type = column.type
                    if not pa.types.is_timestamp(time_type) and not pa.types.is_date(time_type):
                        return None  # not ISO times: the pandas path parses them (scada.timestamp.format)
                    data[name] = np.empty(n_max, dtype=column.to_numpy(zero_copy_only=False).dtype)
                data[name][rows] = column.to_numpy(zero_copy_only=False)
            n += batch.num_rows
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, UnicodeError):
        return None
    if time_type is None:
        return None
    for name in keep:
        data[name] = data[name][:n]
    stamps = pd.DatetimeIndex(data[times[0]])
    tz = getattr(time_type, "tz", None)
    data[times[0]] = stamps.tz_localize("UTC").tz_convert(tz) if tz else stamps
    del stamps
    frame = pd.DataFrame(data, copy=False)  # one block per column: the ingest frees each once parsed
    frame.attrs["header"] = list(header)  # every column of the file, for messages
    return frame


def _read_csv(p: Path, name: str, head: bytes, wanted: list[str] | None = None) -> Table:
    encoding = _detect_encoding(head)
    if encoding != "utf-16" and b"\x00" in head:
        raise DataError(
            f"{name}: binary content, not a text table; export the history as CSV, XLSX or Parquet"
        )
    sample = head.decode(encoding, errors="ignore")
    if not sample.strip():
        raise DataError(f"{name}: the file holds only blank lines; export the history again")
    lines = sample.splitlines()
    sniff_text = "\n".join(lines[:50] if len(lines) > 1 else lines)
    try:
        delimiter = csv.Sniffer().sniff(sniff_text, delimiters=_DELIMITERS).delimiter
    except csv.Error:
        delimiter = ","
    source = Source(name=name, kind="csv", delimiter=delimiter)
    if wanted is not None and delimiter == "," and encoding in ("utf-8", "utf-8-sig") and lines:
        header = next(csv.reader([lines[0].lstrip("\ufeff")], delimiter=delimiter))
        fast = _read_csv_arrow(p, delimiter, header, wanted)
        if fast is not None and len(fast.columns) > 1:
            return Table(frame=fast, source=source, encoding=encoding)
    # Outside ',' files the decimal mark may be ',' and '.' a thousands separator: keep text.
    dtype = None if delimiter == "," else str
    try:
        frame = pd.read_csv(p, sep=delimiter, encoding=encoding, skip_blank_lines=True, dtype=dtype)
    except pd.errors.EmptyDataError:
        raise DataError(f"{name}: no header and no records; export the history again") from None
    except (pd.errors.ParserError, UnicodeError, ValueError) as err:
        raise DataError(
            f"{name}: not a consistent table with delimiter {delimiter!r} ({escape(str(err))}); check "
            f"that every line has the same number of fields"
        ) from None
    if frame.shape[1] == 1:
        only = str(frame.columns[0])
        guess = next((d for d in (" ", ",", ";", "\t", "|", ":") if d in only.strip()), None)
        hint = f"it looks delimited by {guess!r}; " if guess else ""
        raise DataError(
            f"{name}: found a single column {escape(only[:60])!r}; {hint}export the history as CSV "
            f"with ',' or ';' between fields"
        )
    return Table(frame=frame, source=source, encoding=encoding)


# ---------------------------------------------------------------- header rows


def _is_time(cell: object) -> bool:
    if cell is None or cell is pd.NaT or (isinstance(cell, float) and np.isnan(cell)):
        return False
    if isinstance(cell, pd.Timestamp | np.datetime64) or hasattr(cell, "isoformat"):
        return True
    text = str(cell).strip()
    if not text or text.lower() == "nan":
        return False
    return bool(re.search(r"\d{1,4}[-/.]\d{1,2}[-/.]\d{1,4}", text))


def _is_number(cell: object) -> bool:
    if isinstance(cell, int | float | np.integer | np.floating):
        return True
    text = str(cell).strip().replace(" ", "")
    return bool(_NUMBER.match(text)) or text.lower() in ("", "nan", "inf", "-inf")


def strip_header_rows(table: Table, scada: ScadaMap, ts_column: str, value_columns: list[str]) -> Table:
    """Remove the rows under the header that are not records (declared, or detected).

    A row is such a row when its timestamp cell is not a time and most of its mapped value
    cells are not numbers (``m``, ``m3/h``, ``kW``). Declared rows that look like records are
    refused; detected ones are kept in ``table.header_rows`` for the report.
    """
    frame = table.frame
    cols = [c for c in value_columns if c in frame.columns]

    def looks_like_header(i: int) -> bool:
        row = frame.iloc[i]
        if _is_time(row[ts_column]):
            return False
        texts = [c for c in cols if not _is_number(row[c])]
        return len(texts) * 2 >= max(len(cols), 1)

    declared = scada.header_rows
    if declared is not None:
        n = declared
        for i in range(min(n, len(frame))):
            if _is_time(frame.iloc[i][ts_column]) and not looks_like_header(i):
                raise DataError(
                    f"{table.source.name}: scada.header_rows = {declared}, but {table.source.line(i)} "
                    f"holds a record ({escape(str(frame.iloc[i][ts_column]))}); set header_rows to the "
                    f"number of rows between the header and the first record"
                )
        how = "declared" if n else "none"
    else:
        n = 0
        while n < min(10, len(frame)) and looks_like_header(n):
            n += 1
        how = "detected" if n else "none"
    rows = [[escape(str(v)) for v in frame.iloc[i].tolist()] for i in range(min(n, len(frame)))]
    body = frame.iloc[n:].reset_index(drop=True) if n else frame
    if n:
        # The header rows made every column text; give numbers back their type where they are numbers.
        body = body.infer_objects()
    return Table(
        frame=body,
        source=Source(
            name=table.source.name,
            kind=table.source.kind,
            delimiter=table.source.delimiter,
            sheet=table.source.sheet,
            skipped=n,
        ),
        header_rows=rows,
        header_rows_how=how,
        encoding=table.encoding,
    )


# ---------------------------------------------------------------- number formats


@dataclass(frozen=True)
class NumberFormat:
    """How a text column writes numbers: decimal mark and thousands separator (or None)."""

    decimal: str = "."
    thousands: str | None = None


def _evidence(text: pd.Series) -> dict[str, set[str]]:
    """For each separator, the roles its cells prove: ``"decimal"`` or ``"thousands"``."""
    roles: dict[str, set[str]] = {".": set(), ",": set()}
    t = text[text.str.match(_NUMBER.pattern, na=False)].str.lstrip("+-")
    if t.empty:
        return roles
    both = t.str.contains(".", regex=False) & t.str.contains(",", regex=False)
    for s in t[both].unique()[:1000]:
        last = "." if s.rfind(".") > s.rfind(",") else ","
        roles[last].add("decimal")
        roles["," if last == "." else "."].add("thousands")
    for sep in (".", ","):
        only = t[t.str.contains(sep, regex=False) & ~both]
        if only.empty:
            continue
        count = only.str.count(re.escape(sep))
        if bool((count > 1).any()):
            roles[sep].add("thousands")  # 1.234.567
        single = only[count == 1]
        parts = single.str.split(sep, n=1, expand=True, regex=False)
        if parts.shape[1] == 2:
            lead, frac = parts[0], parts[1]
            grouping = (frac.str.len() == 3) & (lead.str.len() <= 3) & ~lead.str.startswith("0")
            if bool((~grouping).any()):
                roles[sep].add("decimal")  # 6,02  0.512  1234.567
    return roles


def file_decimal_mark(frame: pd.DataFrame, columns: list[str], delimiter: str | None) -> str | None:
    """The decimal mark the file's own cells prove (None if nothing does); ``,`` files use ``.``."""
    if delimiter == ",":
        return "."
    marks = set()
    for c in columns:
        if c in frame.columns and frame[c].dtype == object:
            roles = _evidence(frame[c].astype("string").str.strip().str.replace(" ", "", regex=False))
            marks |= {sep for sep, r in roles.items() if "decimal" in r and "thousands" not in r}
    return marks.pop() if len(marks) == 1 else None


def number_format(text: pd.Series, column: str, file_decimal: str | None, source: Source) -> NumberFormat:
    """The number format of a text column, from its cells and then the file's decimal mark.

    Raises DataError when a separator is proved both decimal and thousands, or when every
    cell with a separator fits both readings (``6.374``) and the file proves nothing.
    """
    roles = _evidence(text)
    decimal: str | None = None
    thousands: str | None = None
    for sep in (".", ","):
        r = roles[sep]
        if r == {"decimal", "thousands"}:
            raise DataError(
                f"{source.name}: column {escape(column)!r} uses {sep!r} both as a decimal mark and "
                f"as a thousands separator; export it with one number format"
            )
        if "decimal" in r:
            decimal = sep
        elif "thousands" in r:
            thousands = sep
    used = {sep for sep in (".", ",") if bool(text.str.contains(sep, regex=False).any())}
    open_seps = used - ({decimal} if decimal else set()) - ({thousands} if thousands else set())
    for sep in open_seps:  # only cells like 6.374: decide from the file
        if decimal is not None and decimal != sep:
            thousands = sep
        elif thousands is not None and thousands != sep:
            decimal = sep
        elif file_decimal is not None:
            if file_decimal == sep:
                decimal = sep
            else:
                thousands = sep
        else:
            example = text[text.str.contains(sep, regex=False)].iloc[0]
            raise DataError(
                f"{source.name}: column {escape(column)!r} is ambiguous: every value with {sep!r} has "
                f"three digits after it (e.g. {escape(str(example))!r}), so it may be a decimal mark or "
                f"a thousands separator, and no other column tells; export it with a different "
                f"number of decimals or without thousands separators"
            )
    if decimal is not None and decimal == thousands:
        thousands = None
    return NumberFormat(decimal=decimal or ("," if thousands == "." else "."), thousands=thousands)
