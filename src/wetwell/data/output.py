"""The ingest's output folder: where it may be written, how it is staged, how tables are written.

* :func:`check_out_dir` refuses a folder that would destroy anything but an earlier ingest
  output (the marker file), the current folder, a folder holding an input, a file.
* :func:`staged` writes into a temporary folder beside the target and renames it at the
  end; any exception, SIGTERM or SIGHUP removes it, and :func:`remove_stale_temporaries`
  removes one a ``kill -9`` left behind. So a bad file never leaves half an output.
* :func:`write_table` writes columns of NumPy arrays as Parquet, row group by row group,
  optionally only some rows (the episodes, the view): a large export is never held twice.
"""

from __future__ import annotations

import contextlib
import shutil
import signal
import tempfile
import threading
import uuid
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import pyarrow.parquet as pq

from wetwell.data.episodes import MARKER_FILE
from wetwell.errors import DataError

#: Rows per Parquet row group (pyarrow's own default), and so per chunk held while writing.
ROW_GROUP_ROWS = 1024 * 1024

#: A column given to :func:`write_table`: an array over all rows, or a function of the rows
#: of one chunk (positions among the rows written) that returns that chunk's values.
Column = npt.NDArray[np.generic] | Callable[[slice], npt.NDArray[np.generic]]


def check_out_dir(out_dir: Path, overwrite: bool, protected: tuple[Path, ...] = ()) -> None:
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


def remove_stale_temporaries(out: Path) -> None:
    """Temporary folders an interrupted ingest into ``out`` left behind (killed with -9)."""
    parent = out.absolute().parent
    if parent.is_dir():
        for stale in parent.glob(f".{out.name}.*.tmp"):
            # Only what this stage writes: parquet and json files, the marker, nothing else.
            if stale.is_dir() and all(f.suffix in (".parquet", ".json", "") for f in stale.iterdir()):
                shutil.rmtree(stale, ignore_errors=True)


@contextlib.contextmanager
def terminate_as_exit() -> Iterator[None]:
    """SIGTERM (and SIGHUP) raise SystemExit inside, so a temporary folder is removed."""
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


@contextlib.contextmanager
def staged(out: Path, overwrite: bool, protected: tuple[Path, ...] = ()) -> Iterator[Path]:
    """A temporary folder beside ``out`` to write into; renamed to ``out`` when the block ends.

    An exception (a DataError found late, SIGTERM, SIGHUP) removes the folder and nothing of
    it is left. An existing ``out`` is checked again (:func:`check_out_dir`) and replaced.
    """
    out = out.absolute()
    out.parent.mkdir(parents=True, exist_ok=True)
    with terminate_as_exit():
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
        try:
            yield tmp
            if out.exists():
                check_out_dir(out, overwrite, protected)
                old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
                out.rename(old)
                tmp.rename(out)
                shutil.rmtree(old) if old.is_dir() else old.unlink()
            else:
                tmp.rename(out)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def _arrow(values: npt.NDArray[np.generic]) -> pa.Array:
    if values.dtype.kind == "M":
        return pa.array(values, type=pa.timestamp("ns", tz="UTC"))
    if values.dtype.kind == "U":
        return pa.array(values, type=pa.large_string())  # as pandas writes its str columns
    return pa.array(values)


def write_table(
    path: Path,
    columns: Mapping[str, Column],
    n_rows: int,
    rows: npt.NDArray[np.int64] | None = None,
) -> None:
    """Write ``columns`` to the Parquet file ``path``, one row group of ``ROW_GROUP_ROWS`` at a time.

    An array column holds ``n_rows`` values (``datetime64[ns]`` arrays are UTC timestamps);
    ``rows`` picks the rows to write, in that order (all if None); a callable column gets the
    slice of the written rows of a chunk and returns their values. Only float and timestamp
    columns go without dictionary encoding: on measured floats it costs most of the write time.
    """
    total = n_rows if rows is None else int(rows.size)
    writer: pq.ParquetWriter | None = None
    try:
        for a in range(0, max(total, 1), ROW_GROUP_ROWS):
            part = slice(a, min(a + ROW_GROUP_ROWS, total))
            take = part if rows is None else rows[part]
            chunk = {name: _arrow(col(part) if callable(col) else col[take]) for name, col in columns.items()}
            table = pa.table(chunk)
            if writer is None:
                plain = (pa.types.is_floating, pa.types.is_timestamp)
                small = [f.name for f in table.schema if not any(is_(f.type) for is_ in plain)]
                writer = pq.ParquetWriter(path, table.schema, use_dictionary=small)
            writer.write_table(table, row_group_size=ROW_GROUP_ROWS)
            del chunk, table
    finally:
        if writer is not None:
            writer.close()
