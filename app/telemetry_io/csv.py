"""CSV passes: a header row, then one sample per record (UTF-8, optional BOM, ``\n``/``\r\n``).

Fast path: ``pyarrow.csv`` with explicit column types on slices of about ``_CSV_SLICE_BYTES``
of the body (multi-threaded, the next slice parsed in the background while the batches of the
one before are converted), each record batch converted straight into the final arrays,
allocated once for the body's line count, and freed: the peak is the final arrays and two
slices, not the body's Arrow table; vectorised checks. On any
failure, and when a number cell carries surrounding spaces or tabs (which Arrow's number
reader trims, though they are not allowed), the body is parsed again by a slow precise pass
(Python ``csv``) that locates the physical line; both passes share the number parser (Arrow's
cast) and all value checks.
"""

from __future__ import annotations

import bisect
import csv
import gc
import io
import re
from array import array
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
from numpy.typing import NDArray

from calib_core import REQUIRED_COLUMNS, Telemetry

from .allocation import release
from .cells import ISO_RE, NUMBER_RE, strings_to_float
from .checks import (
    Mode,
    Options,
    build,
    check_columns,
    check_count,
    first_cell_error,
    stack_for,
)
from .errors import CellError, PassTooLarge, PassValidationError, show
from .times import ns_to_unix, parse_time_strings, utc_iso_ns

_CSV_BLOCK_ROWS = 65_536
_CSV_BLOCK_BYTES = 1 << 20
_CSV_SLICE_BYTES = 4 << 20
_BOM = b"\xef\xbb\xbf"
#: A line and its terminator (``\r\n``, ``\r`` or ``\n``), or a last line without one: the
#: physical lines as Python's csv module with newline="" splits them, found in the UTF-8
#: bytes (no byte of a multi-byte character is a CR or an LF).
_LINE_BYTES = re.compile(rb"[^\r\n]*(?:\r\n?|\n)|[^\r\n]+")
#: A space or tab next to a field boundary: a cell that may be a padded number.
_PADDING = tuple(w + s for w in (b" ", b"\t") for s in (b",", b"\n", b"\r")) + tuple(
    s + w for w in (b" ", b"\t") for s in (b",", b"\n", b"\r")
)


class FastPathError(Exception):
    """The fast path cannot decide; the slow pass finds (or rules out) the problem."""


def _may_be_padded(body: bytes) -> bool:
    """Whether a cell may hold surrounding spaces or tabs: two scans of the body when it holds
    neither character, at most fourteen else."""
    if b" " not in body and b"\t" not in body:
        return False
    return body.endswith((b" ", b"\t")) or any(p in body for p in _PADDING)


def _csv_header(body: bytes) -> list[str]:
    end = body.find(b"\n")
    first = body if end < 0 else body[:end]
    try:
        text = first.decode("utf-8").rstrip("\r")
    except UnicodeDecodeError:
        raise PassValidationError("the CSV header is not valid UTF-8", line=1) from None
    try:
        fields = next(csv.reader([text]), [])
    except csv.Error as exc:  # a carriage return inside the header line
        raise PassValidationError(f"the CSV header is not valid CSV: {exc}", line=1) from None
    if not fields or all(f == "" for f in fields):
        raise PassValidationError(
            "a CSV header row naming the columns is required on line 1 "
            f"(e.g. {','.join(REQUIRED_COLUMNS)})",
            line=1,
        )
    looks_data = [f for f in fields if NUMBER_RE.fullmatch(f) or ISO_RE.fullmatch(f)]
    if looks_data:
        raise PassValidationError(
            "line 1 must be a header naming the columns, but it holds data "
            f"({show(looks_data[0])}); add a header such as {','.join(REQUIRED_COLUMNS)}",
            line=1,
        )
    return fields


def parse_csv(body: bytes, opts: Options) -> Telemetry:
    if body.startswith(_BOM):
        body = body[len(_BOM) :]
    header = _csv_header(body)
    check_columns(header, line=1)
    try:
        return _parse_csv_fast(body, header, opts)
    except FastPathError:
        pass  # the precise pass after the except block: the fast path's frames are let go
    # and what they held (its arrays, the reader's batches, partly in reference cycles) is
    # freed and given back before the precise pass allocates its own
    gc.collect()
    release()
    return _parse_csv_slow(body, header, opts)


def _arrow_csv_type(name: str) -> pa.DataType:
    if name == "time":
        return pa.string()
    if name == "mode":
        return pa.dictionary(pa.int32(), pa.string())
    return pa.float64()


def _slices(body: bytes) -> Iterator[tuple[int, int]]:
    """The data of the body (after the header line) in slices of about ``_CSV_SLICE_BYTES``,
    each ending with a line break (a record end on the fast path: no line break inside a
    value) or the body's end."""
    lo = body.find(b"\n") + 1 or len(body)
    while lo < len(body):
        hi = body.find(b"\n", min(lo + _CSV_SLICE_BYTES, len(body)))
        hi = len(body) if hi < 0 else hi + 1
        yield lo, hi
        lo = hi


def _batch_times(batch: pa.RecordBatch) -> NDArray[np.float64] | None:
    """The batch's ``time`` cells as Unix seconds when they take :func:`utc_iso_ns`'s path,
    else None (they are parsed exactly later)."""
    ns = utc_iso_ns(batch.column("time"))
    return None if ns is None else ns_to_unix(ns)


def _open_arrow(
    body: bytes,
    header: list[str],
    types: dict[str, pa.DataType],
    include: list[str],
    times: bool = False,
) -> Iterator[tuple[pa.RecordBatch, NDArray[np.float64] | None]]:
    """The record batches (about ``_CSV_BLOCK_BYTES`` of body each) of the columns
    ``include``: each slice of :func:`_slices` is parsed by Arrow (multi-threaded) in the
    background while the batches of the one before are consumed, so at most two slices are
    held in Arrow form. ``times``: each batch comes with its :func:`_batch_times`, computed in
    the background too (else None). Any Arrow error raises FastPathError."""
    buf = pa.py_buffer(body)
    read_options = pacsv.ReadOptions(
        column_names=header, use_threads=True, block_size=_CSV_BLOCK_BYTES
    )
    parse_options = pacsv.ParseOptions(newlines_in_values=False)
    convert_options = pacsv.ConvertOptions(
        column_types=types,
        include_columns=include,
        null_values=[""],
        strings_can_be_null=False,
        quoted_strings_can_be_null=False,
        check_utf8=True,
    )

    def read(lo: int, hi: int) -> list[tuple[pa.RecordBatch, NDArray[np.float64] | None]]:
        try:
            table = pacsv.read_csv(
                pa.BufferReader(buf.slice(lo, hi - lo)),
                read_options=read_options,
                parse_options=parse_options,
                convert_options=convert_options,
            )
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError):
            raise FastPathError() from None
        return [(b, _batch_times(b) if times else None) for b in table.to_batches()]

    slices = _slices(body)
    with ThreadPoolExecutor(1, thread_name_prefix="csv-slices") as pool:
        first = next(slices, None)
        pending = pool.submit(read, *first) if first is not None else None
        while pending is not None:
            batches = pending.result()
            after = next(slices, None)
            pending = pool.submit(read, *after) if after is not None else None
            yield from batches
            del batches


def _has_padded_number(body: bytes, header: list[str]) -> bool:
    """Whether a numeric cell has surrounding spaces or tabs (Arrow's number reader trims
    them); read again as text, one batch at a time, only when the body holds a blank next to
    a field boundary."""
    if not _may_be_padded(body):
        return False
    numeric = [h for h in header if h not in ("time", "mode")]
    for batch, _ in _open_arrow(body, header, dict.fromkeys(numeric, pa.string()), numeric):
        for h in numeric:
            if pc.any(pc.match_substring_regex(batch.column(h), r"^[ \t]|[ \t]$")).as_py():
                return True
    return False


def _row_capacity(body: bytes, opts: Options) -> int:
    """The most data rows the body can hold on the fast path (a record per line, no line break
    inside a value; blank lines hold none), at most the row limit."""
    u = np.frombuffer(body, dtype=np.uint8)
    step = 1 << 20
    breaks = sum(int(np.count_nonzero(u[i : i + step] == 10)) for i in range(0, u.size, step))
    lines = breaks + (0 if body.endswith(b"\n") else 1)
    return max(0, min(lines - 1, opts.max_samples))


class _FastColumns:
    """The final arrays of the fast path, allocated once for :func:`_row_capacity` rows (pages
    never written are never resident) and filled one Arrow batch at a time, so that the body's
    Arrow form is held for one batch only. ``failed``: a batch the fast path cannot convert
    (a null, a cell error, an ``mtq`` other than 0 or 1); the later batches are only counted
    (the row limit comes first). ``mtq`` is kept as booleans (a byte a row, not eight)."""

    def __init__(self, header: list[str], capacity: int) -> None:
        self.capacity = capacity
        self.stacks: dict[tuple[str, ...], NDArray[np.float64]] = {}
        self.numbers: dict[str, NDArray[np.float64]] = {}
        self.mtq = np.empty(capacity if "mtq" in header else 0, dtype=bool)
        for h in header:
            if h not in ("time", "mode", "mtq"):
                dest = stack_for(h, capacity, self.stacks)
                self.numbers[h] = np.empty(capacity) if dest is None else dest
        self.time = np.empty(capacity)
        self.fmt: str | None = None
        self.labels: dict[str, int] = {}
        self.codes: NDArray[np.integer[Any]] = np.empty(capacity, np.uint8)
        self.rows = 0
        self.failed = False

    def add(self, batch: pa.RecordBatch, unix: NDArray[np.float64] | None = None) -> None:
        """One batch; ``unix``: its times when already parsed (see :func:`_batch_times`)."""
        lo, hi = self.rows, self.rows + batch.num_rows
        self.rows = hi
        # more rows than lines (a lone carriage return): the slow pass reads them
        self.failed |= hi > self.capacity
        if self.failed:
            return
        if any(c.null_count for c in batch.columns):
            self.failed = True
            return
        for h, dest in self.numbers.items():
            dest[lo:hi] = batch.column(h).to_numpy(zero_copy_only=False)
        if self.mtq.size:
            flags = batch.column("mtq").to_numpy(zero_copy_only=False)
            if not ((flags == 0) | (flags == 1)).all():  # NaN too: the slow pass names it
                self.failed = True
                return
            self.mtq[lo:hi] = flags != 0
        try:
            if unix is not None and self.fmt != "unix":
                self.time[lo:hi], self.fmt = unix, "iso"
            else:
                self.time[lo:hi], self.fmt = parse_time_strings(batch.column("time"), self.fmt)
        except CellError:
            self.failed = True
            return
        self._add_modes(batch.column("mode"), lo, hi)

    def _add_modes(self, col: pa.DictionaryArray, lo: int, hi: int) -> None:
        labels = self.labels
        local = [labels.setdefault(str(v), len(labels)) for v in col.dictionary.to_pylist()]
        idx = np.asarray(col.indices.to_numpy(zero_copy_only=False))
        remap = np.asarray(local, dtype=np.int32)
        if remap.size and not np.array_equal(remap, np.arange(remap.size)):
            idx = remap[idx]
        if len(self.labels) > 256 and self.codes.dtype == np.uint8:
            self.codes = self.codes.astype(np.int32)
        self.codes[lo:hi] = idx

    def columns(self) -> tuple[dict[str, NDArray[np.float64]], Mode]:
        """The filled arrays (``rows`` of them; cut to size, one at a time, when blank lines
        left some capacity unused) and the modes."""
        n = self.rows

        def cut(a: Any) -> Any:
            return a if len(a) == n else np.ascontiguousarray(a[:n])

        cols: dict[str, NDArray[np.float64]] = {}
        for h in self.numbers:
            group = next((g for g in self.stacks if h in g), None)
            if group is None:
                cols[h] = cut(self.numbers[h])
            else:
                self.stacks[group] = stack = cut(self.stacks[group])
                cols[h] = stack[:, group.index(h)]
        cols["time"] = cut(self.time)
        if self.mtq.size:
            cols["mtq"] = cut(self.mtq)  # booleans: every rule on mtq holds for them
        self.numbers, self.stacks = {}, {}
        self.time = np.empty(0)
        mode = Mode(list(self.labels), cut(self.codes))
        return cols, mode


def _parse_csv_fast(body: bytes, header: list[str], opts: Options) -> Telemetry:
    if _has_padded_number(body, header):
        raise FastPathError()
    types = {h: _arrow_csv_type(h) for h in header}
    batches = _open_arrow(body, header, types, header, times=True)
    first = next(batches, None)
    # the lines are counted while the second slice is parsed in the background
    out = _FastColumns(header, _row_capacity(body, opts))
    if first is not None:
        out.add(*first)
        del first
    for batch, unix in batches:
        out.add(batch, unix)
        del batch, unix
    release()
    n = out.rows
    if n > opts.max_samples:
        raise PassTooLarge(n, opts.max_samples)
    if n == 0 or out.failed:
        raise FastPathError()
    cols, mode = out.columns()
    del out
    try:
        return build(cols, mode, opts, n)
    except CellError:
        raise FastPathError() from None


def _decode_csv(body: bytes, header: list[str]) -> str:
    try:
        return body.decode("utf-8")
    except UnicodeDecodeError as e:
        prefix = body[: e.start].decode("utf-8")
        line = prefix.count("\n") + prefix.count("\r") - prefix.count("\r\n") + 1
        recs = [r for r in csv.reader(io.StringIO(prefix, newline="")) if r]
        at_line_start = prefix == "" or prefix.endswith(("\n", "\r"))
        row: int | None = len(recs) if at_line_start else len(recs) - 1
        fields = 1 if at_line_start or not recs else len(recs[-1])
        col = header[fields - 1] if fields <= len(header) else None
        if not row or row < 1:
            row, col = None, None
        raise PassValidationError("invalid UTF-8", row=row, line=line, column=col) from None


class _Lines:
    """The physical line of every row, stored as the rows where the line stops being the
    previous row's plus one (after blank lines, multi-line records), not one number a row."""

    def __init__(self) -> None:
        self.rows = array("q")  # a row where the offset changes, and the line there
        self.starts = array("q")
        self.count = 0

    def __len__(self) -> int:
        return self.count

    def append(self, line: int) -> None:
        if not self.rows or self[self.count - 1] + 1 != line:
            self.rows.append(self.count)
            self.starts.append(line)
        self.count += 1

    def __getitem__(self, i: int) -> int:
        j = bisect.bisect_right(self.rows, i) - 1
        return self.starts[j] + (i - self.rows[j])


class _SlowPass:
    """The precise pass: Python ``csv`` records with physical lines, converted per block of
    ``_CSV_BLOCK_ROWS`` rows (the first cell problem of a block is reported at once)."""

    def __init__(self, header: list[str], opts: Options) -> None:
        self.header = header
        self.opts = opts
        self.lines = _Lines()  # the physical line of every row
        self.buf: list[list[str]] = [[] for _ in header]
        self.parts: dict[str, list[NDArray[np.float64]]] = {h: [] for h in header if h != "mode"}
        self.mode_parts: list[pa.Array] = []
        self.fmt: str | None = None

    def _convert(self, name: str, arr: pa.Array) -> Callable[[], None]:
        def run() -> None:
            if name == "time":
                vals, self.fmt = parse_time_strings(arr, self.fmt)
                self.parts["time"].append(vals)
            elif name == "mode":
                self.mode_parts.append(arr)
            else:
                vals = strings_to_float(arr, name)
                if name == "mtq" and bool(np.all((vals == 0.0) | (vals == 1.0))):
                    vals = vals.astype(bool)  # a byte a row until the pass is assembled
                self.parts[name].append(vals)

        return run

    def flush(self) -> None:
        base = len(self.lines) - len(self.buf[0])
        if not self.buf[0]:
            return
        arrays = [pa.array(col, pa.string()) for col in self.buf]
        try:
            pairs = zip(self.header, arrays, strict=True)
            first_cell_error([self._convert(h, a) for h, a in pairs])
        except CellError as e:
            i = base + e.index
            raise PassValidationError(
                e.message, row=i + 1, line=self.lines[i], column=e.column
            ) from None
        for col in self.buf:
            col.clear()
        release()

    def add(self, rec: list[str], start: int) -> None:
        """One non-blank record starting on physical line ``start``."""
        ncol = len(self.header)
        if len(rec) != ncol:
            self.flush()
            raise PassValidationError(
                f"expected {ncol} fields ({','.join(self.header)}), got {len(rec)}",
                row=len(self.lines) + 1,
                line=start,
                column=self.header[len(rec)] if len(rec) < ncol else None,
            )
        if len(self.lines) >= self.opts.max_samples:
            raise PassTooLarge(len(self.lines) + 1, self.opts.max_samples, at_least=True)
        self.lines.append(start)
        for col, cell in zip(self.buf, rec, strict=True):
            col.append(cell)
        if len(self.buf[0]) >= _CSV_BLOCK_ROWS:
            self.flush()

    def finish(self) -> Telemetry:
        self.flush()
        n = len(self.lines)
        check_count(n, self.opts)
        # each column's blocks are joined (a group's straight into its (n, k) array) and freed
        cols: dict[str, NDArray[np.float64]] = {}
        stacks: dict[tuple[str, ...], NDArray[np.float64]] = {}
        for name in list(self.parts):
            parts = self.parts.pop(name)
            dest = stack_for(name, n, stacks) if name != "time" else None
            cols[name] = dest = np.empty(n) if dest is None else dest
            lo = 0
            for part in parts:
                dest[lo : lo + len(part)] = part
                lo += len(part)
            del parts
        mode = Mode.from_arrow(pa.chunked_array(self.mode_parts, pa.string()))
        try:
            return build(cols, mode, self.opts, n)
        except CellError as e:
            raise PassValidationError(
                e.message, row=e.index + 1, line=self.lines[e.index], column=e.column
            ) from None


def _parse_csv_slow(body: bytes, header: list[str], opts: Options) -> Telemetry:
    """The precise pass (:class:`_SlowPass`) over the whole body."""
    _decode_csv(body, header)  # checked as UTF-8 (the first bad byte is reported), not kept
    # the lines as Python's csv with newline="" splits them, decoded one at a time from the
    # body (the whole text, or an io.StringIO of it, would be held beside the rows' values)
    lines = (m.group().decode("utf-8") for m in _LINE_BYTES.finditer(body))
    reader = csv.reader(lines, strict=True)
    slow = _SlowPass(header, opts)
    try:
        next(reader, None)
        prev = reader.line_num
        for rec in reader:
            start = prev + 1
            prev = reader.line_num
            if rec:
                slow.add(rec, start)
    except csv.Error as e:
        raise PassValidationError(
            f"malformed CSV: {e}", row=len(slow.lines) + 1, line=reader.line_num
        ) from None
    del lines, reader
    return slow.finish()
