"""Apache Parquet product (pyarrow): one row per sample, row groups written as they fill.

Columns: ``time`` (timestamp[ns, UTC]), ``mode`` (dictionary-encoded string), ``bx_raw``,
``by_raw``, ``bz_raw`` and ``bx``, ``by``, ``bz`` (corrected), float64 nT in the magnetometer
frame; with ``bias`` also ``bias_x..z`` (the total bias applied), ``ob_x..z`` (the bias
already subtracted on board) and ``residual_x..z`` (bias - ob), as the CSV's. The schema
metadata key ``magbias`` holds the product description (JSON: spacecraft, span, the applied
estimates with method and validity, uncorrected intervals, ``bias``); each field has ``unit``
and ``description`` metadata.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from numpy.typing import NDArray

from .common import BIAS_QUANTITIES, Chunk, ProductMeta, bias_vectors, unix_to_ns

#: rows per row group (about 7 MB of columns); memory stays below two of them
ROW_GROUP_ROWS = 131_072

_AXES = ("x", "y", "z")


# Parquet encodings: a dictionary for the mode only (tried on the float columns it costs half
# the writing time and, after its fallback to plain pages, doubles the file); the times as
# deltas (DELTA_BINARY_PACKED: a regular cadence packs to a few bits); the floats with
# BYTE_STREAM_SPLIT, whose byte planes zstd compresses twice as fast as interleaved doubles
def _encodings(schema: pa.Schema) -> dict[str, Any]:
    floats = [n for n in schema.names if n not in ("time", "mode")]
    return {
        "use_dictionary": ["mode"],
        "column_encoding": {"time": "DELTA_BINARY_PACKED"}
        | dict.fromkeys(floats, "BYTE_STREAM_SPLIT"),
    }


def _schema(meta: ProductMeta, bias: bool = False) -> pa.Schema:
    def vec(name: str, what: str) -> pa.Field:
        return pa.field(
            name,
            pa.float64(),
            metadata={"unit": "nT", "description": what, "frame": "magnetometer"},
        )

    fields = [
        pa.field("time", pa.timestamp("ns", tz="UTC"), metadata={"description": "sample time"}),
        pa.field(
            "mode",
            pa.dictionary(pa.int32(), pa.string()),
            metadata={"description": "attitude mode"},
        ),
        *(vec(f"b{a}_raw", f"raw field, {a} axis") for a in _AXES),
        *(vec(f"b{a}", f"corrected field (raw - bias), {a} axis") for a in _AXES),
    ]
    if bias:
        fields += [
            vec(f"{p}_{a}", f"{what}, {a} axis") for p, what in BIAS_QUANTITIES for a in _AXES
        ]
    doc: dict[str, Any] = {"format": "magbias-corrected/1", **asdict(meta), "bias": bias}
    return pa.schema(fields, metadata={"magbias": json.dumps(doc)})


def _modes(mode: NDArray[np.str_]) -> pa.DictionaryArray:
    """Mode labels as a dictionary array built from their runs (labels come in long runs):
    no per-sample Python string, one sorted dictionary per row group."""
    n = mode.shape[0]
    starts = np.flatnonzero(np.concatenate([[n > 0], mode[1:] != mode[:-1]]))
    run_labels = [str(x) for x in mode[starts].tolist()]
    labels = sorted(set(run_labels))
    code_of = {label: i for i, label in enumerate(labels)}
    codes = np.repeat(
        np.array([code_of[x] for x in run_labels], dtype=np.int32),
        np.diff(np.append(starts, n)),
    )
    return pa.DictionaryArray.from_arrays(pa.array(codes), pa.array(labels, type=pa.string()))


def _table(schema: pa.Schema, parts: list[Chunk], bias: bool) -> pa.Table:
    """One row group from chunks: Arrow arrays straight from the numpy columns."""
    t = np.concatenate([p[0] for p in parts])
    mode = np.concatenate([p[3] for p in parts])
    vectors = [np.concatenate([p[1] for p in parts]), np.concatenate([p[2] for p in parts])]
    if bias:
        per_part = [bias_vectors(p) for p in parts]
        vectors += [np.concatenate([v[q] for v in per_part]) for q in range(len(BIAS_QUANTITIES))]
    cols: list[pa.Array] = [
        pa.array(unix_to_ns(t), type=pa.timestamp("ns", tz="UTC")),
        _modes(mode),
        *(pa.array(np.ascontiguousarray(v[:, k])) for v in vectors for k in range(3)),
    ]
    return pa.Table.from_arrays(cols, schema=schema)


def write_parquet(
    path: Path, chunks: Iterable[Chunk], meta: ProductMeta, *, bias: bool = False
) -> int:
    """Write the product to ``path`` (zstd-compressed); returns the number of samples.
    ``bias``: also the per-sample bias columns (module docstring).

    Each row group is encoded and compressed in a helper thread (pyarrow releases the GIL)
    while the next one is read and corrected: at most two row groups are in memory."""
    schema = _schema(meta, bias)
    total = 0
    with (
        pq.ParquetWriter(path, schema, compression="zstd", **_encodings(schema)) as writer,
        ThreadPoolExecutor(max_workers=1, thread_name_prefix="parquet-write") as pool,
    ):
        pending: Future[None] | None = None

        def flush(table: pa.Table) -> None:
            nonlocal pending
            if pending is not None:
                pending.result()
            pending = pool.submit(writer.write_table, table, row_group_size=table.num_rows or None)

        buf: list[Chunk] = []
        rows = 0
        for chunk in chunks:
            buf.append(chunk)
            rows += chunk[0].shape[0]
            if rows >= ROW_GROUP_ROWS:
                flush(_table(schema, buf, bias))
                total += rows
                buf, rows = [], 0
        if rows or total == 0:
            flush(_table(schema, buf, bias) if buf else schema.empty_table())
            total += rows
        if pending is not None:
            pending.result()
    return total
