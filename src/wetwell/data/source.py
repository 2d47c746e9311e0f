"""Where a record came from: the file and its row numbering, for error messages and reports.

A CSV record is named by its line in the file (the header is line 1, so record 0 is line 2),
which is what a user sees in an editor; a Parquet record by its 1-based row number.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069]")


def escape(text: str) -> str:
    """``text`` with control characters (and bidirectional overrides) shown as ``\\xNN`` escapes,
    so a header or cell read from a file cannot rewrite the terminal or the message."""
    return _CONTROL.sub(
        lambda m: repr(m.group())[1:-1] if ord(m.group()) < 0x100 else f"\\u{ord(m.group()):04x}", text
    )


@dataclass(frozen=True)
class Source:
    """A SCADA export being read: its display name and how its records are numbered."""

    name: str
    kind: str  # "csv", "xlsx", "xls" or "parquet"
    delimiter: str | None = None
    sheet: str | None = None
    skipped: int = 0  # rows under the header that are not records (a units row)

    @property
    def _first(self) -> int:
        # The header is line / row 1 of a CSV file or a sheet; Parquet rows count from 1.
        return (2 if self.kind in ("csv", "xlsx", "xls") else 1) + self.skipped

    @property
    def _word(self) -> str:
        return "lines" if self.kind == "csv" else "rows"

    def where(self, positions: npt.ArrayLike, max_ranges: int = 3) -> str:
        """``"scada.csv lines 1042-1354, 2001"`` for 0-based record positions in file order."""
        where = f"{self.name} (sheet {self.sheet!r})" if self.sheet else self.name
        return f"{where} {self._word} {describe_rows(positions, self._first, max_ranges)}"

    def line(self, position: int) -> str:
        """The display number of one 0-based record position."""
        return f"{self._word[:-1]} {int(position) + self._first}"


def describe_rows(positions: npt.ArrayLike, first: int = 1, max_ranges: int = 3) -> str:
    """Compress sorted record positions into ranges: ``"1042-1354, 2001 (+5 more ranges)"``.

    ``first`` is the display number of position 0.
    """
    p = np.unique(np.asarray(positions, dtype=np.int64)) + first
    if p.size == 0:
        return "(none)"
    breaks = np.flatnonzero(np.diff(p) != 1)
    starts = np.concatenate([[p[0]], p[breaks + 1]])
    ends = np.concatenate([p[breaks], [p[-1]]])
    parts = [
        f"{a}" if a == b else f"{a}-{b}" for a, b in zip(starts[:max_ranges], ends[:max_ranges], strict=True)
    ]
    text = ", ".join(parts)
    if starts.size > max_ranges:
        text += f" (+{starts.size - max_ranges} more ranges)"
    return text
