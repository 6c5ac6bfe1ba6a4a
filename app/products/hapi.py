"""HAPI data streams (csv, binary, json) from the column chunks of
:func:`app.services.hapi.iter_columns`, one chunk at a time.

- csv: one record a line, ``Time`` then each vector's components; numbers are the shortest
  text that reads back to the same float64 (pyarrow's CSV writer, no quoting);
- binary: per record ``Time`` as 24 ASCII bytes, doubles as little-endian IEEE 754 float64,
  integers as little-endian int32 (a numpy structured array per chunk);
- json: the info header with ``"format": "json"`` and ``"data"``: one array per record,
  ``["2026-03-20T00:00:00.000Z", [bx, by, bz], ...]``.

``include=header`` puts the info header first (csv and binary: each line prefixed ``#``).
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from app.services.hapi import TIME_LENGTH, Columns, Parameter
from calib_core import FloatArray, unix_to_iso_array

MEDIA_TYPES = {"csv": "text/csv", "binary": "application/octet-stream", "json": "application/json"}
_CSV_OPTIONS = pacsv.WriteOptions(include_header=False, quoting_style="none")


def _times(t: FloatArray) -> Any:
    return unix_to_iso_array(t).astype(f"S{TIME_LENGTH}")


def _csv_chunk(t: FloatArray, cols: Columns, params: tuple[Parameter, ...]) -> bytes:
    arrays: dict[str, pa.Array] = {"Time": pa.array(unix_to_iso_array(t), pa.string())}
    for p in params:
        v = cols[p.name]
        for j in range(v.shape[1]):
            arrays[f"{p.name}_{j}"] = pa.array(v[:, j])
    sink = io.BytesIO()
    pacsv.write_csv(pa.table(arrays), sink, _CSV_OPTIONS)
    return sink.getvalue()


def binary_dtype(params: tuple[Parameter, ...]) -> np.dtype[Any]:
    fields: list[Any] = [("Time", f"S{TIME_LENGTH}")]
    for p in params:
        fields.append((p.name, "<f8" if p.type == "double" else "<i4", (3,)))
    return np.dtype(fields)


def _binary_chunk(t: FloatArray, cols: Columns, params: tuple[Parameter, ...]) -> bytes:
    rec = np.empty(t.shape[0], dtype=binary_dtype(params))
    rec["Time"] = _times(t)
    for p in params:
        rec[p.name] = cols[p.name]
    return rec.tobytes()


def _json_chunk(t: FloatArray, cols: Columns, params: tuple[Parameter, ...]) -> bytes:
    times = unix_to_iso_array(t).tolist()
    values = [cols[p.name].tolist() for p in params]
    rows = [[tm, *(v[i] for v in values)] for i, tm in enumerate(times)]
    return json.dumps(rows, separators=(",", ":"))[1:-1].encode()


def commented(header: dict[str, Any]) -> bytes:
    text = json.dumps(header, indent=1)
    return "".join(f"#{line}\n" for line in text.splitlines()).encode()


def stream(
    fmt: str,
    chunks: Iterable[tuple[FloatArray, Columns]],
    params: tuple[Parameter, ...],
    header: dict[str, Any] | None,
) -> Iterator[bytes]:
    """The response body; ``header``: the info header to put first (always for json)."""
    if fmt == "json":
        head = json.dumps({**(header or {}), "format": "json"}, separators=(",", ":"))
        yield head[:-1].encode() + b',"data":['
        first = True
        for t, cols in chunks:
            yield (b"" if first else b",") + _json_chunk(t, cols, params)
            first = False
        yield b"]}"
        return
    if header is not None:
        yield commented({**header, "format": fmt})
    encode = _csv_chunk if fmt == "csv" else _binary_chunk
    for t, cols in chunks:
        yield encode(t, cols, params)
