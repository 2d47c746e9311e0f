"""Where a record came from: the file and its row numbering, for error messages and reports.

A CSV record is named by its line in the file (the header is line 1, so record 0 is line 2),
which is what a user sees in an editor; a Parquet record by its 1-based row number.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Source:
    """A SCADA export being read: its display name and how its records are numbered."""

    name: str
    kind: str  # "csv" or "parquet"
    delimiter: str | None = None

    @property
    def _first(self) -> int:
        return 2 if self.kind == "csv" else 1

    @property
    def _word(self) -> str:
        return "lines" if self.kind == "csv" else "rows"

    def where(self, positions: npt.ArrayLike, max_ranges: int = 3) -> str:
        """``"scada.csv lines 1042-1354, 2001"`` for 0-based record positions in file order."""
        return f"{self.name} {self._word} {describe_rows(positions, self._first, max_ranges)}"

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
