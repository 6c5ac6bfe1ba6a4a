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

from .checks import Mode, Options, check_columns, check_count
from .columns import ColumnSource, convert_columns
from .errors import CellError, PassTooLarge, PassValidationError
from .times import ns_to_unix, parse_time_strings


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


class _Table(ColumnSource):
    def __init__(self, table: pa.Table, opts: Options) -> None:
        self.table = table
        self.opts = opts

    def _column(self, name: str) -> pa.ChunkedArray:
        col = self.table.column(name)
        if col.null_count:
            i = int(np.argmax(np.asarray(col.is_null().to_numpy(zero_copy_only=False))))
            raise CellError(i, name, "empty cell (null)")
        return col

    def time(self) -> NDArray[np.float64]:
        col = self._column("time")
        typ = col.type
        if pa.types.is_timestamp(typ):
            ns = col.cast(pa.timestamp("ns")).cast(pa.int64()).to_numpy()
            return ns_to_unix(np.asarray(ns, dtype=np.int64))
        if _is_text(typ):
            size = _expanded_size(col)
            if size > self.opts.max_decoded_bytes:
                raise PassTooLarge(size, self.opts.max_decoded_bytes, unit="bytes once decoded")
            return parse_time_strings(col.cast(pa.string()).combine_chunks())[0]
        if pa.types.is_integer(typ) or pa.types.is_floating(typ):
            return np.asarray(col.to_numpy(), dtype=np.float64)
        raise PassValidationError(
            f"column 'time' has type {typ}; use float Unix seconds, a timestamp "
            "or ISO 8601 strings",
            column="time",
        )

    def mode(self) -> Mode:
        col = self._column("mode")
        if not _is_text(col.type):
            raise PassValidationError(
                f"column 'mode' has type {col.type}; strings are required", column="mode"
            )
        return Mode.from_arrow(col)

    def number(self, name: str) -> NDArray[np.float64]:
        col = self._column(name)
        typ = col.type
        numeric = pa.types.is_integer(typ) or pa.types.is_floating(typ)
        if not (numeric or (name == "mtq" and pa.types.is_boolean(typ))):
            raise PassValidationError(
                f"column {name!r} has type {typ}; a numeric column is required", column=name
            )
        return np.asarray(col.cast(pa.float64()).to_numpy(), dtype=np.float64)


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
        text = [f.name for f in pf.schema_arrow if _is_text(f.type)]
        table = pq.ParquetFile(pa.BufferReader(body), read_dictionary=text).read()
    except (pa.ArrowException, OSError) as e:
        raise PassValidationError(f"not a valid Parquet file: {e}") from None
    return convert_columns(names, _Table(table, opts), opts, n)
