"""Parquet passes: one column per pass column.

Read from the footer first: the row count (against the row limit) and the column chunks'
uncompressed sizes, with numeric columns counted at their decoded 8 bytes a row (against the
decode limit), both before any page is decompressed. String columns are read as dictionaries
and the size of their decoded values is checked before they are expanded.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from numpy.typing import NDArray

from calib_core import Telemetry

from .cells import first_empty
from .checks import Mode, Options, check_columns, check_count
from .columns import ColumnSource, convert_columns
from .errors import CellError, PassTooLarge, PassValidationError
from .times import BLOCK_ROWS, ns_to_unix, parse_time_strings


def _is_text(typ: pa.DataType) -> bool:
    if pa.types.is_dictionary(typ):
        typ = typ.value_type
    return bool(pa.types.is_string(typ) or pa.types.is_large_string(typ))


def _decoded_size(pf: pq.ParquetFile, n: int) -> int:
    """Bytes the columns decode to at least: the uncompressed pages, and 8 bytes a row for
    every column of fixed width (whose pages may encode many rows in few bytes)."""
    md = pf.metadata
    total = 0
    for j, field in enumerate(pf.schema_arrow):
        groups = range(md.num_row_groups)
        pages = sum(md.row_group(i).column(j).total_uncompressed_size for i in groups)
        total += pages if _is_text(field.type) else max(pages, 8 * n)
    return total


def _expanded_size(col: pa.ChunkedArray) -> int:
    """Bytes of a dictionary string column once expanded to plain strings."""
    total = 0
    for ch in col.chunks:
        if pa.types.is_dictionary(ch.type):
            lengths = np.asarray(pc.binary_length(ch.dictionary).to_numpy(zero_copy_only=False))
            idx = np.asarray(ch.indices.fill_null(0).to_numpy(zero_copy_only=False))
            total += int(lengths.astype(np.int64)[idx].sum()) if lengths.size else 0
        else:
            total += ch.nbytes
    return total


def _dictionary_rows_bound(body: bytes, pf: pq.ParquetFile, name: str) -> int:
    """An upper bound of the bytes a string column expands to, from its footer and its
    dictionaries alone: per row group, the uncompressed pages (plain values) plus, when the
    chunk has a dictionary, 4 + its longest value bytes a row. The dictionary of a chunk is the
    one of its first row, read alone (a chunk holds at most one dictionary page)."""
    md = pf.metadata
    j = pf.schema_arrow.get_field_index(name)
    total = 0
    for i in range(md.num_row_groups):
        chunk = md.row_group(i).column(j)
        rows = md.row_group(i).num_rows
        longest = 0
        if chunk.has_dictionary_page and rows:
            first = pq.ParquetFile(pa.BufferReader(body), metadata=md, read_dictionary=[name])
            batch = next(first.iter_batches(batch_size=1, row_groups=[i], columns=[name]), None)
            col = batch.column(0) if batch is not None else None
            if col is not None and pa.types.is_dictionary(col.type) and len(col.dictionary):
                lengths = pc.binary_length(col.dictionary)
                longest = int(pc.max(lengths).as_py() or 0)
        total += chunk.total_uncompressed_size + rows * (4 + longest)
    return total


def _check_rows(name: str, rows: int, declared: int, at_most: bool = False) -> None:
    """A column must hold the rows the footer declares (``at_most``: not more, so far)."""
    if rows > declared or (rows != declared and not at_most):
        raise PassValidationError(
            f"not a valid Parquet file: column {name!r} holds {rows} rows, the footer "
            f"declares {declared}"
        )


class _Table(ColumnSource):
    """The columns of a Parquet file, each read when it is converted (and freed after); two
    at a time (Arrow decodes without the GIL while the other thread parses the times)."""

    threads = 2

    def __init__(self, body: bytes, pf: pq.ParquetFile, opts: Options) -> None:
        self.body = body
        self.metadata = pf.metadata
        self.pf = pf
        self.opts = opts

    def _read(self, name: str, dictionary: bool = False) -> pa.ChunkedArray:
        pf = pq.ParquetFile(
            pa.BufferReader(self.body),
            metadata=self.metadata,
            read_dictionary=[name] if dictionary else None,
        )
        return pf.read(columns=[name], use_threads=False).column(0)

    def _column(self, name: str, dictionary: bool = False) -> pa.ChunkedArray:
        col = self._read(name, dictionary)
        _check_rows(name, len(col), self.metadata.num_rows)
        if col.null_count:
            i = int(np.argmax(np.asarray(col.is_null().to_numpy(zero_copy_only=False))))
            raise CellError(i, name, "empty cell (null)")
        return col

    def time(self) -> NDArray[np.float64]:
        typ = self.pf.schema_arrow.field("time").type
        if pa.types.is_timestamp(typ):
            col = self._column("time").cast(pa.timestamp("ns")).cast(pa.int64())
            return np.concatenate([ns_to_unix(c.to_numpy()) for c in col.chunks])
        if _is_text(typ):
            limit = self.opts.max_decoded_bytes
            if _dictionary_rows_bound(self.body, self.pf, "time") <= limit:
                # bounded without expanding: read as plain strings (no dictionary to build)
                return self._time_batches()
            col = self._column("time", dictionary=True)
            size = _expanded_size(col)
            if size > limit:
                raise PassTooLarge(size, limit, unit="bytes once decoded")
            return parse_time_strings(col.cast(pa.string()).combine_chunks())[0]
        if pa.types.is_integer(typ) or pa.types.is_floating(typ):
            return np.asarray(self._column("time").to_numpy(), dtype=np.float64)
        raise PassValidationError(
            f"column 'time' has type {typ}; use float Unix seconds, a timestamp "
            "or ISO 8601 strings",
            column="time",
        )

    def _time_batches(self) -> NDArray[np.float64]:
        """ISO times read and parsed per batch of rows (no whole column of strings). The first
        null, else the first empty cell, else the first bad time is reported, as for a whole
        column."""
        pf = pq.ParquetFile(pa.BufferReader(self.body), metadata=self.metadata)
        out = np.empty(self.metadata.num_rows, dtype=np.float64)
        fmt: str | None = None
        null = empty = None
        bad: CellError | None = None
        lo = 0
        for batch in pf.iter_batches(batch_size=BLOCK_ROWS, columns=["time"], use_threads=False):
            arr = batch.column(0)
            if arr.null_count:
                nulls = np.asarray(arr.is_null().to_numpy(zero_copy_only=False))
                null = lo + int(np.argmax(nulls))
                break
            _check_rows("time", lo + len(arr), len(out), at_most=True)
            arr = arr.cast(pa.string())
            at = first_empty(arr) if empty is None else None
            if at is not None:
                empty = lo + at
            if empty is None and bad is None:
                try:
                    out[lo : lo + len(arr)], fmt = parse_time_strings(arr, fmt)
                except CellError as e:
                    bad = CellError(lo + e.index, e.column, e.message)
            lo += len(arr)
        if null is None:
            _check_rows("time", lo, len(out))
        if null is not None:
            raise CellError(null, "time", "empty cell (null)")
        if empty is not None:
            raise CellError(empty, "time", "empty cell")
        if bad is not None:
            raise bad
        return out

    def mode(self) -> Mode:
        typ = self.pf.schema_arrow.field("mode").type
        if not _is_text(typ):
            raise PassValidationError(
                f"column 'mode' has type {typ}; strings are required", column="mode"
            )
        return Mode.from_arrow(self._column("mode", dictionary=True))

    def number(self, name: str) -> NDArray[np.float64]:
        typ = self.pf.schema_arrow.field(name).type
        numeric = pa.types.is_integer(typ) or pa.types.is_floating(typ)
        if not (numeric or (name == "mtq" and pa.types.is_boolean(typ))):
            raise PassValidationError(
                f"column {name!r} has type {typ}; a numeric column is required", column=name
            )
        return np.asarray(self._column(name).cast(pa.float64()).to_numpy(), dtype=np.float64)


def parse_parquet(body: bytes, opts: Options) -> Telemetry:
    """A Parquet pass (package docstring for the rules)."""
    try:
        pf = pq.ParquetFile(pa.BufferReader(body))
        names = list(pf.schema_arrow.names)
        check_columns(names, line=None)
        n = int(pf.metadata.num_rows)
        check_count(n, opts)
        size = _decoded_size(pf, n)
        if size > opts.max_decoded_bytes:
            raise PassTooLarge(size, opts.max_decoded_bytes, unit="bytes once decompressed")
        opts.decoded(size)
        return convert_columns(names, _Table(body, pf, opts), opts, n)
    except (pa.ArrowException, OSError) as e:
        raise PassValidationError(f"not a valid Parquet file: {e}") from None
