"""Telemetry pass parsing, validation and export (the pass format of docs/telemetry.md).

Parsing: :func:`parse_pass` turns an uploaded body (CSV, columnar JSON, NPZ or Parquet) into a
:class:`calib_core.telemetry.Telemetry`, or raises :class:`PassValidationError` naming the row,
the CSV line and the column of the first problem (nothing is ever partially returned), or
:class:`PassTooLarge` (HTTP 413), or :class:`UnsupportedContentType` (HTTP 415).

Order of checks (the first failing one is reported):

1. structure: header (CSV), duplicate / unknown / missing columns, all-or-none groups
   (quaternion, ephemeris, onboard bias), column lengths (JSON, NPZ, Parquet), zero rows, row limit;
2. cells, in row-major order: empty cells, unparseable numbers or times, a mix of ISO 8601 and
   Unix-seconds times in one column;
3. values, the smallest row over all rules: NaN/inf, ``mtq`` not 0/1, bad ``mode`` label
   (empty, leading/trailing whitespace, longer than 64 characters), times outside 1900-2199,
   |B| above the sensor range, times not strictly increasing, quaternion norm off 1 by more
   than the tolerance (within it: normalised; a norm already 1 to 4 ulp is left as given).

Times: ISO 8601 (``2026-03-20T00:00:00.000Z``; any number of fraction digits, ``Z``, ``±HH:MM``,
``±HHMM`` or ``±HH`` offsets converted to UTC; no offset means UTC; ``T``, ``t`` or a space
between date and time) are parsed exactly to integer nanoseconds (digits beyond the 9th round the
nanosecond half up) and then converted to the nearest float64 Unix second, so equal instants give
equal floats and an ISO time equals the Unix-seconds number with the same decimal digits. Unix
seconds are parsed as float64 (nearest double). One format per column.

Numbers: CSV cells are decimal text without surrounding spaces or tabs (a padded cell is
answered 422 naming its row and column); JSON numbers; numeric arrays in NPZ and Parquet.

Modules: :mod:`.csv`, :mod:`.json`, :mod:`.npz`, :mod:`.parquet` (one reader per format),
:mod:`.columns` (the column converter the JSON, NPZ and Parquet readers share),
:mod:`.checks` (structure and value rules), :mod:`.times` and :mod:`.cells` (cell parsing),
:mod:`.export` (the writers), :mod:`.errors`, :mod:`.allocation` (the allocator settings that
keep freed column buffers from staying resident), :mod:`.warm` (the small passes of
:func:`warm_up`).

Memory per upload (``bench/upload_memory.py``, docs/telemetry.md "Memory per upload"): nothing
is decompressed or built before the declared sizes pass the limits. ``max_samples`` bounds the
rows, checked from the JSON array's commas, the ``.npy`` headers and the Parquet footer (CSV:
while reading); ``max_decoded_bytes`` (the upload byte limit) bounds what NPZ members and
Parquet columns decode to (zip central directory; ``.npy`` shape and dtype against the member's
size; Parquet page sizes with 8 bytes a row for numeric columns; string dictionaries before
they are expanded), so a compressed body is held to the bounds of an uncompressed one. The
stated bound: the peak memory of a parse, on top of the body, is at most 3x the body, and for
NPZ and Parquet 3x the larger of the body and the declared decoded size (so at most 3x
``max_decoded_bytes``), in a process that has run :func:`warm_up` (the server does at start).
It holds for the lean paths (CSV read in Arrow batches straight into the final arrays; JSON
arrays of plain numbers and unescaped strings read from the bytes; NPZ members stored
uncompressed read in place; Parquet columns one at a time); JSON arrays left to the standard
decoder and CSV bodies the fast path refuses (read again by the precise pass) take more, and
:func:`memory_bound`, the bound an upload reserves from the upload memory budget
(``MEMORY_PER_BODY_BYTE``, and for NPZ and Parquet ``MEMORY_PER_DECODED_BYTE`` of the declared
decoded size, reported through ``parse_pass(reserve=...)`` before anything is decompressed),
covers those too.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from calib_core import Telemetry

from .allocation import configure as configure_allocation
from .checks import Options
from .csv import parse_csv
from .errors import PassTooLarge, PassValidationError, UnsupportedContentType
from .export import iter_samples_csv, iter_samples_json, write_pass_csv
from .json import parse_json
from .npz import parse_npz
from .parquet import parse_parquet

__all__ = [
    "PassTooLarge",
    "PassValidationError",
    "UnsupportedContentType",
    "iter_samples_csv",
    "iter_samples_json",
    "memory_bound",
    "parse_pass",
    "warm_up",
    "write_pass_csv",
]

_CONTENT_TYPES: dict[str, str] = {
    "text/csv": "csv",
    "application/csv": "csv",
    "application/json": "json",
    "application/x-npz": "npz",
    "application/vnd.apache.parquet": "parquet",
    "application/x-parquet": "parquet",
}
#: Worst-case peak memory of a parse per byte of body, the body itself included (measured
#: with bench/upload_memory.py and the paths it does not take, rounded up with a margin; kept
#: from before the readers were made leaner: the precise CSV pass of an invalid body measured
#: 6.7x, a CSV bomb parsed and encoded for storage 6.3x, JSON arrays left to the standard
#: decoder 4x; the first parse of a process that has not run :func:`warm_up` is within them).
#: NPZ and Parquet: until the declared decoded size is known (a body stored uncompressed).
MEMORY_PER_BODY_BYTE: dict[str, float] = {"csv": 11.0, "json": 7.0, "npz": 5.0, "parquet": 7.0}
#: NPZ and Parquet: peak memory per byte of the declared decoded size (on top of the body).
MEMORY_PER_DECODED_BYTE: dict[str, float] = {"npz": 4.5, "parquet": 6.0}
_READERS = {"csv": parse_csv, "json": parse_json, "npz": parse_npz, "parquet": parse_parquet}


def _kind(content_type: str) -> str | None:
    return _CONTENT_TYPES.get(content_type.split(";", 1)[0].strip().lower())


def memory_bound(content_type: str, body_bytes: int, decoded_bytes: int = 0) -> int:
    """Worst-case peak memory (bytes, the body included) of parsing a body of ``body_bytes``
    of this content type; for NPZ and Parquet also at least the bound from the declared
    decoded size ``decoded_bytes``. An unsupported type is refused before parsing: the body."""
    kind = _kind(content_type)
    if kind is None:
        return body_bytes
    bound = MEMORY_PER_BODY_BYTE[kind] * body_bytes
    if kind in MEMORY_PER_DECODED_BYTE:
        bound = max(bound, body_bytes + MEMORY_PER_DECODED_BYTE[kind] * decoded_bytes)
    return math.ceil(bound)


def parse_pass(
    body: bytes,
    content_type: str,
    *,
    sensor_range_nT: float = 100_000.0,
    quaternion_tolerance: float = 1e-3,
    max_samples: int = 10_000_000,
    max_decoded_bytes: int = 512 << 20,
    reserve: Callable[[int], None] | None = None,
) -> Telemetry:
    """Parse and validate one telemetry pass (docs/telemetry.md; module docstring for the rules).

    ``content_type``: ``text/csv`` / ``application/csv``, ``application/json`` (columnar),
    ``application/x-npz``, ``application/vnd.apache.parquet`` / ``application/x-parquet``;
    parameters such as ``charset`` are ignored. Returns times as float64 Unix seconds (UTC),
    fields in nT (magnetometer frame), quaternions normalised. ``max_decoded_bytes`` bounds
    what a compressed body (NPZ, Parquet) may decode to (413 above it). ``reserve``: called
    with :func:`memory_bound` of the declared decoded size of a compressed body before it is
    decompressed (it may raise to refuse the parse).
    """
    kind = _kind(content_type)
    if kind is None:
        raise UnsupportedContentType(
            f"unsupported content type {content_type!r}; use one of {', '.join(_CONTENT_TYPES)}"
        )
    size = len(body)

    def on_decoded(decoded_bytes: int) -> None:
        if reserve is not None:
            reserve(memory_bound(content_type, size, decoded_bytes))

    opts = Options(
        sensor_range_nT, quaternion_tolerance, max_samples, max_decoded_bytes, on_decoded
    )
    configure_allocation()
    return _READERS[kind](body, opts)


def warm_up(rows: int = 2_000) -> None:
    """Parse a small valid pass of every format once (:mod:`.warm`), so that the one-time
    costs of a first parse in the process are paid now and not by the next upload."""
    from .warm import warm_up as run

    run(parse_pass, rows)
