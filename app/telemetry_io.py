"""Telemetry pass parsing, validation and export (pass format contract v1, telemetry.md).

Parsing: :func:`parse_pass` turns an uploaded body (CSV, columnar JSON, NPZ or Parquet) into a
:class:`calib_core.telemetry.Telemetry`, or raises :class:`PassValidationError` naming the row,
the CSV line and the column of the first problem (nothing is ever partially returned), or
:class:`PassTooLarge` (HTTP 413), or :class:`UnsupportedContentType` (HTTP 415).

Order of checks (the first failing one is reported):

1. structure: header (CSV), duplicate / unknown / missing columns, all-or-none groups
   (quaternion, ephemeris), column lengths (JSON, NPZ, Parquet), zero rows, row limit;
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

CSV fast path: ``pyarrow.csv`` with explicit column types (multi-threaded), vectorised checks.
On any failure the body is parsed again by a slow precise pass (Python ``csv``) that locates the
physical line; both passes share the number parser (Arrow's) and all value checks.

Export: :func:`write_pass_csv` (the pass format, round-trip exact), :func:`iter_samples_csv` and
:func:`iter_samples_json` (``time,bx,by,bz``; ISO 8601 UTC times rounded to the millisecond;
values rounded to 3 decimals exactly as Python's ``format(v, '.3f')``, i.e. correctly rounded,
ties to even on the binary value, ``-0.000`` for small negatives), formatted with vectorised
numpy byte matrices, never a Python loop per sample.
"""

from __future__ import annotations

import csv
import io
import json
import re
from array import array
from collections.abc import Callable, Iterator, Sequence
from decimal import ROUND_HALF_EVEN, Decimal
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv
from numpy.typing import ArrayLike, NDArray

from app.storage.codec import mode_runs
from calib_core.telemetry import (
    ALL_COLUMNS,
    EPHEMERIS_COLUMNS,
    QUATERNION_COLUMNS,
    REQUIRED_COLUMNS,
    Telemetry,
)
from calib_core.timeutil import unix_to_iso

__all__ = [
    "PassTooLarge",
    "PassValidationError",
    "UnsupportedContentType",
    "iter_samples_csv",
    "iter_samples_json",
    "parse_pass",
    "write_pass_csv",
]

#: Earliest and latest accepted sample time (Unix seconds): 1900-01-01 and 2200-01-01 UTC.
T_MIN_UNIX = -2_208_988_800.0
T_MAX_UNIX = 7_258_118_400.0
#: Longest accepted ``mode`` label (characters).
MAX_MODE_LABEL = 64

_B_COLUMNS = ("bx", "by", "bz")
_CONTENT_TYPES: dict[str, str] = {
    "text/csv": "csv",
    "application/csv": "csv",
    "application/json": "json",
    "application/x-npz": "npz",
    "application/vnd.apache.parquet": "parquet",
    "application/x-parquet": "parquet",
}
_CSV_BLOCK_ROWS = 65_536
_CSV_BLOCK_BYTES = 4 << 20


# --------------------------------------------------------------------------------------------
# errors


class PassValidationError(ValueError):
    """A pass that breaks the format (HTTP 400/422). ``row`` is the 1-based sample index (the
    first data row is row 1), ``line`` the CSV physical line (the header is line 1), ``column``
    the column name (or a comma-joined group such as ``bx,by,bz``); each may be None."""

    def __init__(
        self,
        message: str,
        *,
        row: int | None = None,
        line: int | None = None,
        column: str | None = None,
    ) -> None:
        self.row = row
        self.line = line
        self.column = column
        self.reason = message
        parts: list[str] = []
        if row is not None:
            parts.append(f"row {row}" + (f" (line {line})" if line is not None else ""))
        elif line is not None:
            parts.append(f"line {line}")
        if column is not None:
            parts.append(f"column {column!r}")
        super().__init__((", ".join(parts) + ": " if parts else "") + message)


class PassTooLarge(ValueError):  # noqa: N818 (name fixed by the API)
    """More samples than the configured limit (HTTP 413)."""

    def __init__(self, samples: int, limit: int, *, at_least: bool = False) -> None:
        self.samples = samples
        self.limit = limit
        more = "at least " if at_least else ""
        super().__init__(f"pass has {more}{samples} samples, more than the limit of {limit}")


class UnsupportedContentType(ValueError):  # noqa: N818 (name fixed by the API)
    """A body content type that is not a pass format (HTTP 415)."""


class _CellError(Exception):
    """A problem at a 0-based row index of one column; converted to PassValidationError."""

    def __init__(self, index: int, column: str | None, message: str) -> None:
        super().__init__(message)
        self.index = index
        self.column = column
        self.message = message


class _FastPathError(Exception):
    pass


def _show(value: object, limit: int = 40) -> str:
    s = repr(value)
    return s if len(s) <= limit else s[: limit - 3] + "..."


# --------------------------------------------------------------------------------------------
# public entry point


def parse_pass(
    body: bytes,
    content_type: str,
    *,
    sensor_range_nT: float = 100_000.0,
    quaternion_tolerance: float = 1e-3,
    max_samples: int = 10_000_000,
) -> Telemetry:
    """Parse and validate one telemetry pass (telemetry.md; module docstring for the rules).

    ``content_type``: ``text/csv`` / ``application/csv``, ``application/json`` (columnar),
    ``application/x-npz``, ``application/vnd.apache.parquet`` / ``application/x-parquet``;
    parameters such as ``charset`` are ignored. Returns times as float64 Unix seconds (UTC),
    fields in nT (magnetometer frame), quaternions normalised.
    """
    kind = _CONTENT_TYPES.get(content_type.split(";", 1)[0].strip().lower())
    if kind is None:
        raise UnsupportedContentType(
            f"unsupported content type {content_type!r}; use one of {', '.join(_CONTENT_TYPES)}"
        )
    opts = _Options(sensor_range_nT, quaternion_tolerance, max_samples)
    if kind == "csv":
        return _parse_csv(bytes(body), opts)
    if kind == "json":
        return _parse_json(bytes(body), opts)
    if kind == "npz":
        return _parse_npz(bytes(body), opts)
    return _parse_parquet(bytes(body), opts)


class _Options:
    def __init__(self, sensor_range_nT: float, quaternion_tolerance: float, max_samples: int):
        self.sensor_range_nT = float(sensor_range_nT)
        self.quaternion_tolerance = float(quaternion_tolerance)
        self.max_samples = int(max_samples)


# --------------------------------------------------------------------------------------------
# columns (structure)

_NUMBER_RE = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_ISO_RE = re.compile(
    r"([0-9]{4})-([0-9]{2})-([0-9]{2})[Tt ]([0-9]{2}):([0-9]{2}):([0-9]{2})"
    r"(?:\.([0-9]+))?(Z|z|[+-][0-9]{2}(?::?[0-9]{2})?)?",
    re.ASCII,
)


#: housekeeping columns (telemetry.md): hk_<name>, float, units in the name
_HK_NAME = re.compile(r"hk_[A-Za-z0-9_]+", re.ASCII)


def _check_columns(names: Sequence[str], line: int | None) -> None:
    """Duplicate, unknown, missing and partial-group columns (telemetry.md, "Columns")."""
    seen: set[str] = set()
    dups = [n for n in names if n in seen or seen.add(n)]  # type: ignore[func-returns-value]
    if dups:
        raise PassValidationError(
            f"duplicate column {', '.join(repr(d) for d in dict.fromkeys(dups))}",
            line=line,
            column=",".join(dict.fromkeys(dups)),
        )
    unknown = [n for n in names if n not in ALL_COLUMNS and not _HK_NAME.fullmatch(n)]
    if unknown:
        s = "s" if len(unknown) > 1 else ""
        raise PassValidationError(
            f"unknown column{s} {', '.join(repr(u) for u in unknown)} "
            f"(allowed: {', '.join(ALL_COLUMNS)})",
            line=line,
            column=",".join(unknown),
        )
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        s = "s" if len(missing) > 1 else ""
        raise PassValidationError(
            f"missing required column{s} {', '.join(repr(m) for m in missing)}",
            line=line,
            column=",".join(missing),
        )
    for group, what in ((QUATERNION_COLUMNS, "quaternion"), (EPHEMERIS_COLUMNS, "ephemeris")):
        present = [c for c in group if c in seen]
        if present and len(present) != len(group):
            absent = [c for c in group if c not in seen]
            raise PassValidationError(
                f"{what} columns must be given all {len(group)} or none: missing "
                f"{', '.join(repr(a) for a in absent)} (present: {', '.join(present)})",
                line=line,
                column=",".join(absent),
            )


def _check_count(n: int, opts: _Options, line: int | None = None) -> None:
    if n > opts.max_samples:
        raise PassTooLarge(n, opts.max_samples)
    if n == 0:
        raise PassValidationError("the pass has no data rows", line=line)


# --------------------------------------------------------------------------------------------
# cells: numbers


def _first_cast_failure(arr: pa.Array, typ: pa.DataType) -> int:
    """Index of the first element of ``arr`` that Arrow cannot cast to ``typ`` (bisection)."""
    lo, hi = 0, len(arr)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        try:
            pc.cast(arr.slice(lo, mid - lo), typ)
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            hi = mid
        else:
            lo = mid
    return lo


def _first_empty(arr: pa.Array) -> int | None:
    empty = np.asarray(pc.equal(pc.binary_length(arr), 0).to_numpy(zero_copy_only=False))
    if empty.any():
        return int(np.argmax(empty))
    return None


def _strings_to_float(arr: pa.Array, column: str) -> NDArray[np.float64]:
    """Arrow's float64 parser (the same as the CSV fast path) on a string array."""
    i = _first_empty(arr)
    if i is not None:
        raise _CellError(i, column, "empty cell")
    try:
        out = pc.cast(arr, pa.float64())
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        i = _first_cast_failure(arr, pa.float64())
        raise _CellError(i, column, f"{_show(arr[i].as_py())} is not a number") from None
    return np.asarray(out.to_numpy(zero_copy_only=False), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# cells: times

_DAYS_IN_MONTH = np.array([0, 31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31], dtype=np.int64)


def _days_from_civil(y: NDArray[np.int64], m: NDArray[np.int64], d: NDArray[np.int64]) -> Any:
    """Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant, "chrono-Compatible
    Low-Level Date Algorithms", 2013)."""
    y = y - (m <= 2)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    doy = (153 * (m + np.where(m > 2, -3, 9)) + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


def _civil_from_days(z: NDArray[np.int64]) -> tuple[Any, Any, Any]:
    """Inverse of :func:`_days_from_civil` (same source)."""
    z = z + 719468
    era = np.floor_divide(z, 146097)
    doe = z - era * 146097
    yoe = (doe - doe // 1460 + doe // 36524 - doe // 146096) // 365
    doy = doe - (365 * yoe + yoe // 4 - yoe // 100)
    mp = (5 * doy + 2) // 153
    d = doy - (153 * mp + 2) // 5 + 1
    m = np.where(mp < 10, mp + 3, mp - 9)
    y = yoe + era * 400 + (m <= 2)
    return y, m, d


def sec_ns_to_unix(sec: NDArray[np.int64], frac_ns: NDArray[np.int64]) -> NDArray[np.float64]:
    """Whole seconds + nanoseconds (0..1e9-1) to float64 Unix seconds, correctly rounded for
    |t| >= 2**21 s: the whole seconds are exact, the fraction is rounded once, then the sum (the
    exact value is never within that first rounding error of a tie of the sum)."""
    return np.asarray(sec.astype(np.float64) + frac_ns.astype(np.float64) / 1e9, np.float64)


def ns_to_unix(ns: NDArray[np.int64]) -> NDArray[np.float64]:
    """Integer nanoseconds since 1970 to float64 Unix seconds (see :func:`sec_ns_to_unix`)."""
    s, r = np.divmod(np.asarray(ns, dtype=np.int64), 1_000_000_000)
    return sec_ns_to_unix(s, r)


def _string_matrix_parts(arr: pa.Array) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
    """Offsets (n+1) and the data bytes of an Arrow string array without nulls."""
    if pa.types.is_large_string(arr.type):
        arr = arr.cast(pa.string())
    bufs = arr.buffers()
    n = len(arr)
    offsets = np.frombuffer(bufs[1], dtype=np.int32, count=n + 1, offset=arr.offset * 4)
    data = np.frombuffer(bufs[2], dtype=np.uint8) if bufs[2] is not None else np.empty(0, np.uint8)
    return offsets.astype(np.int64), data


def _iso_layout(s: str) -> tuple[int, int] | None:
    """(fraction digits, zone kind) of one ISO time, or None if it is not ISO 8601."""
    m = _ISO_RE.fullmatch(s)
    if m is None:
        return None
    frac = m.group(7) or ""
    zone = m.group(8) or ""
    if zone == "":
        kind = 0
    elif zone in ("Z", "z"):
        kind = 1
    elif len(zone) == 3:
        kind = 2
    elif len(zone) == 5:
        kind = 3
    else:
        kind = 4
    return len(frac), kind


def _iso_group_ns(mat: NDArray[np.uint8], nfrac: int, kind: int) -> tuple[Any, Any, Any, Any]:
    """Parse the rows of a C-contiguous (n, L) byte matrix that share one ISO layout.

    Returns (layout_ok, whole Unix seconds, nanoseconds 0..999,999,999, range_code); range_code
    is 0 for a valid instant, else a key of ``_RANGE_MESSAGES``. The 16-byte prefix
    ``YYYY-MM-DDTHH:MM`` is validated and converted once per run of rows with identical prefix
    bytes (a minute of data); the rest per row.
    """
    n, width = mat.shape
    mat = np.ascontiguousarray(mat)
    w0 = np.ndarray((n,), dtype=np.uint64, buffer=mat, offset=0, strides=(width,))
    w1 = np.ndarray((n,), dtype=np.uint64, buffer=mat, offset=8, strides=(width,))
    change = np.ones(n, dtype=bool)
    change[1:] = (w0[1:] != w0[:-1]) | (w1[1:] != w1[:-1])
    starts = np.flatnonzero(change)
    runs = np.diff(np.append(starts, n))
    head = mat[starts, :16]

    def digits(m: NDArray[np.uint8], cols: Sequence[int]) -> tuple[Any, Any]:
        """Integer value of the digit columns and a per-row 'all digits' mask."""
        ok = np.ones(m.shape[0], dtype=bool)
        v = np.zeros(m.shape[0], dtype=np.int32)
        for c in cols:
            d = m[:, c] - np.uint8(48)
            ok &= d < 10
            v = v * 10 + d
        return v, ok

    # per run: date, hour, minute
    year, ok_y = digits(head, (0, 1, 2, 3))
    month, ok_mo = digits(head, (5, 6))
    day, ok_d = digits(head, (8, 9))
    hour, ok_h = digits(head, (11, 12))
    minute, ok_mi = digits(head, (14, 15))
    sep = head[:, 10]
    ok_run = ok_y & ok_mo & ok_d & ok_h & ok_mi
    ok_run &= (head[:, 4] == 45) & (head[:, 7] == 45) & (head[:, 13] == 58)
    ok_run &= (sep == 84) | (sep == 116) | (sep == 32)
    y, m = year.astype(np.int64), month.astype(np.int64)
    leap = (y % 4 == 0) & ((y % 100 != 0) | (y % 400 == 0))
    mclip = np.clip(m, 1, 12)
    dim = _DAYS_IN_MONTH[mclip] + ((mclip == 2) & leap)
    rcode = np.zeros(starts.shape[0], dtype=np.int64)
    rcode[minute > 59] = 4
    rcode[hour > 23] = 3
    rcode[(day < 1) | (day > dim)] = 2
    rcode[(m < 1) | (m > 12)] = 1
    rcode[(y < 1900) | (y >= 2200)] = 7
    days = _days_from_civil(y, mclip, np.clip(day, 1, 31).astype(np.int64))
    base = np.where(rcode == 0, days * 86400 + hour * 3600 + minute * 60, 0)
    # per row: ":SS[.fff...][zone]"
    ok = np.repeat(ok_run, runs)
    ok &= mat[:, 16] == 58
    second, ok_s = digits(mat, (17, 18))
    ok &= ok_s
    sod = second.copy()
    code = np.zeros(n, dtype=np.int64)
    zpos = 19 + (nfrac + 1 if nfrac else 0)
    if kind == 1:
        ok &= (mat[:, zpos] == 90) | (mat[:, zpos] == 122)
    elif kind >= 2:
        sign_byte = mat[:, zpos]
        ok &= (sign_byte == 43) | (sign_byte == 45)
        zh, ok_zh = digits(mat, (zpos + 1, zpos + 2))
        zm = np.zeros_like(zh)
        ok &= ok_zh
        if kind == 3:
            zm, ok_zm = digits(mat, (zpos + 3, zpos + 4))
            ok &= ok_zm
        elif kind == 4:
            ok &= mat[:, zpos + 3] == 58
            zm, ok_zm = digits(mat, (zpos + 4, zpos + 5))
            ok &= ok_zm
        sod = sod - np.where(sign_byte == 45, -1, 1).astype(np.int32) * (zh * 3600 + zm * 60)
        code[(zh > 23) | (zm > 59)] = 6
    code[second > 59] = 5
    rfull = np.repeat(rcode, runs)
    code = np.where(rfull != 0, rfull, code)
    sec = np.repeat(base, runs) + sod
    frac_ns = np.zeros(n, dtype=np.int64)
    if nfrac:
        ok &= mat[:, 19] == 46
        k = min(nfrac, 9)
        frac, ok_f = digits(mat, range(20, 20 + k))
        frac_ns = frac.astype(np.int64) * 10 ** (9 - k)
        if nfrac > 9:
            _, ok_rest = digits(mat, range(29, 20 + nfrac))
            ok &= ok_rest
            up = mat[:, 29] >= 53  # round the nanosecond half up on the 10th digit
            frac_ns += up
            carry = frac_ns >= 1_000_000_000
            sec = sec + carry
            frac_ns -= carry * 1_000_000_000
        ok &= ok_f
    return ok, sec, frac_ns, code


_RANGE_MESSAGES = {
    1: "month out of range",
    2: "day out of range for the month",
    3: "hour out of range",
    4: "minute out of range",
    5: "second out of range (leap seconds cannot be represented in Unix time)",
    6: "zone offset out of range",
    7: "year outside 1900-2199",
}


def _iso_to_unix(arr: pa.Array, column: str = "time") -> NDArray[np.float64]:
    """Exact ISO 8601 parse of a string array (no nulls) to float64 Unix seconds (UTC).

    Vectorised per layout (length, fraction digits, zone form): the first unparsed row gives a
    template, every row of that length is checked against it and parsed at once, and so on.
    """
    offsets, data = _string_matrix_parts(arr)
    n = len(arr)
    lengths = np.diff(offsets)
    sec_out = np.zeros(n, dtype=np.int64)
    ns_out = np.zeros(n, dtype=np.int64)
    pending = np.ones(n, dtype=bool)
    first_bad: tuple[int, str] | None = None
    uniform = n > 0 and bool(np.all(lengths == lengths[0]))
    r = 0
    while True:
        s = arr[r].as_py()
        layout = _iso_layout(s)
        if layout is None:
            msg = f"{_show(s)} is not an ISO 8601 time"
            if _NUMBER_RE.fullmatch(s):
                msg = f"{_show(s)} is Unix seconds but row 1 is an ISO 8601 time (mixed formats)"
            if first_bad is None or r < first_bad[0]:
                first_bad = (r, msg)
            break
        nfrac, kind = layout
        length = len(s.encode())
        if uniform:
            o0 = int(offsets[0])
            mat = data[o0 : o0 + n * length].reshape(n, length)
            ok, sec, ns, code = _iso_group_ns(mat, nfrac, kind)
            if ok.all():
                sec_out, ns_out = sec, ns
                pending[:] = False
                rows = None
            else:
                rows = np.arange(n)
        else:
            rows = np.flatnonzero(pending & (lengths == length))
            mat = data[offsets[rows][:, None] + np.arange(length)[None, :]]
            ok, sec, ns, code = _iso_group_ns(mat, nfrac, kind)
        if rows is not None:
            good = rows[ok]
            sec_out[good] = sec[ok]
            ns_out[good] = ns[ok]
            pending[good] = False
        bad_range = ok & (code != 0)
        if bad_range.any():
            j = int(np.argmax(bad_range))
            row = j if rows is None else int(rows[j])
            if first_bad is None or row < first_bad[0]:
                text = _show(arr[row].as_py())
                first_bad = (row, f"{text} is not a valid time: {_RANGE_MESSAGES[int(code[j])]}")
        uniform = False
        if pending[r]:  # the template always matches itself; guard against a loop
            first_bad = (r, f"{_show(s)} is not an ISO 8601 time")
            break
        rest = np.flatnonzero(pending[r:])
        if rest.size == 0:
            break
        r += int(rest[0])
    if first_bad is not None:
        raise _CellError(first_bad[0], column, first_bad[1])
    return sec_ns_to_unix(sec_out, ns_out)


def _parse_time_strings(
    arr: pa.Array, fmt: str | None = None, column: str = "time"
) -> tuple[NDArray[np.float64], str]:
    """Times from strings: format decided by the first row (or ``fmt``), one per column."""
    i = _first_empty(arr)
    if i is not None:
        raise _CellError(i, column, "empty cell")
    if len(arr) == 0:
        return np.empty(0, dtype=np.float64), fmt or "unix"
    if fmt is None:
        fmt = "unix" if _NUMBER_RE.fullmatch(arr[0].as_py()) else "iso"
    if fmt == "unix":
        try:
            out = pc.cast(arr, pa.float64())
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            i = _first_cast_failure(arr, pa.float64())
            s = arr[i].as_py()
            if _ISO_RE.fullmatch(s):
                msg = f"{_show(s)} is an ISO 8601 time but row 1 is Unix seconds (mixed formats)"
            else:
                msg = f"{_show(s)} is not a time (Unix seconds, as in row 1)"
            raise _CellError(i, column, msg) from None
        return np.asarray(out.to_numpy(zero_copy_only=False), dtype=np.float64), fmt
    return _iso_to_unix(arr, column), fmt


# --------------------------------------------------------------------------------------------
# values (shared by every format)


class _Mode:
    """``mode`` as a dictionary: labels and one code per row."""

    def __init__(self, labels: Sequence[str], codes: NDArray[np.integer[Any]]):
        self.labels = list(labels)
        self.codes = np.asarray(codes, dtype=np.int64)

    @staticmethod
    def from_arrow(arr: pa.Array | pa.ChunkedArray) -> _Mode:
        chunks = arr.chunks if isinstance(arr, pa.ChunkedArray) else [arr]
        labels: dict[str, int] = {}
        parts: list[NDArray[np.int64]] = []
        for ch in chunks:
            if not pa.types.is_dictionary(ch.type):
                ch = pc.dictionary_encode(ch)
            local = [labels.setdefault(str(v), len(labels)) for v in ch.dictionary.to_pylist()]
            remap = np.asarray(local, dtype=np.int64)
            idx = np.asarray(ch.indices.to_numpy(zero_copy_only=False), dtype=np.int64)
            parts.append(remap[idx] if remap.size else idx)
        codes = np.concatenate(parts) if parts else np.empty(0, np.int64)
        return _Mode(list(labels), codes)

    def array(self) -> NDArray[np.str_]:
        width = max((len(s) for s in self.labels), default=1) or 1
        lab = np.array(self.labels, dtype=f"<U{width}")
        return lab[self.codes] if lab.size else np.empty(0, dtype=f"<U{width}")


def _first_true(mask: NDArray[np.bool_]) -> int | None:
    if mask.size and mask.any():
        return int(np.argmax(mask))
    return None


def _show_time(t: float) -> str:
    if T_MIN_UNIX <= t < T_MAX_UNIX:
        return f"{unix_to_iso(t, 'microseconds')} ({t!r})"
    return repr(t)


def _build(cols: dict[str, NDArray[np.float64]], mode: _Mode, opts: _Options, n: int) -> Telemetry:
    """Value checks (module docstring, step 3) and the Telemetry. Raises _CellError."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _build_checked(cols, mode, opts, n)


def _build_checked(
    cols: dict[str, NDArray[np.float64]], mode: _Mode, opts: _Options, n: int
) -> Telemetry:
    found: list[tuple[int, int, str, Callable[[], str]]] = []

    def add(rule: int, mask: NDArray[np.bool_], column: str, msg: Callable[[int], str]) -> None:
        i = _first_true(mask)
        if i is not None:
            found.append((i, rule, column, lambda: msg(i)))

    def nonfinite(a: NDArray[np.float64]) -> Callable[[int], str]:
        return lambda i: "NaN is not allowed" if np.isnan(a[i]) else "infinite value"

    for name in (*ALL_COLUMNS, *sorted(k for k in cols if _HK_NAME.fullmatch(k))):
        if name in cols:
            add(0, ~np.isfinite(cols[name]), name, nonfinite(cols[name]))
    if "mtq" in cols:
        m = cols["mtq"]
        add(1, (m != 0) & (m != 1), "mtq", lambda i: f"mtq must be 0 or 1, got {m[i]:g}")
    bad_labels = {}
    for code, lab in enumerate(mode.labels):
        if lab == "":
            bad_labels[code] = "empty mode label"
        elif lab != lab.strip():
            bad_labels[code] = f"mode label {_show(lab)} has leading or trailing whitespace"
        elif len(lab) > MAX_MODE_LABEL:
            bad_labels[code] = f"mode label longer than {MAX_MODE_LABEL} characters"
    if bad_labels:
        codes = mode.codes
        add(
            2,
            np.isin(codes, list(bad_labels)),
            "mode",
            lambda i: bad_labels[int(codes[i])],
        )
    t = cols["time"]
    add(
        3,
        (t < T_MIN_UNIX) | (t >= T_MAX_UNIX),
        "time",
        lambda i: f"time {t[i]!r} is outside 1900-2199 (Unix seconds expected)",
    )
    b = np.column_stack([cols[c] for c in _B_COLUMNS])
    bnorm = np.sqrt(np.einsum("ij,ij->i", b, b))
    add(
        4,
        bnorm > opts.sensor_range_nT,
        ",".join(_B_COLUMNS),
        lambda i: (
            f"|B| = {bnorm[i]:.3f} nT exceeds the sensor range of {opts.sensor_range_nT:g} nT"
        ),
    )
    if n > 1:
        dt = np.diff(t)
        nonincr = np.concatenate([[False], dt <= 0])

        def time_msg(i: int) -> str:
            what = "duplicates" if t[i] == t[i - 1] else "is earlier than"
            return (
                f"time {_show_time(t[i])} {what} the previous row's {_show_time(t[i - 1])}: "
                "times must be strictly increasing"
            )

        add(5, nonincr, "time", time_msg)
    q = None
    if "qw" in cols:
        q = np.column_stack([cols[c] for c in QUATERNION_COLUMNS])
        qn = np.sqrt(np.einsum("ij,ij->i", q, q))
        add(
            6,
            np.abs(qn - 1.0) > opts.quaternion_tolerance,
            ",".join(QUATERNION_COLUMNS),
            lambda i: (
                f"quaternion norm {qn[i]:.6g} differs from 1 by more than "
                f"{opts.quaternion_tolerance:g}"
            ),
        )
    if found:
        i, _, column, msg = min(found, key=lambda f: (f[0], f[1]))
        raise _CellError(i, column, msg())
    if q is not None:
        # normalise, but leave rows whose norm is already 1 to rounding (4 ulp) bit-identical,
        # so that writing and parsing a unit quaternion again is exact
        off = np.abs(qn - 1.0) > 4 * np.finfo(np.float64).eps
        q[off] = q[off] / qn[off, None]
    r = v = None
    if "x" in cols:
        r = np.column_stack([cols[c] for c in EPHEMERIS_COLUMNS[:3]])
        v = np.column_stack([cols[c] for c in EPHEMERIS_COLUMNS[3:]])
    return Telemetry(
        time_unix=t,
        b_nT=b,
        mode=mode.array(),
        quat_wxyz=q,
        r_km=r,
        v_km_s=v,
        mtq=(cols["mtq"] != 0) if "mtq" in cols else None,
        temperature_C=cols.get("temperature"),
        hk={k: c for k, c in cols.items() if _HK_NAME.fullmatch(k)},
    )


def _first_cell_error(converters: Sequence[Callable[[], None]]) -> None:
    """Run column converters; raise the row-major first _CellError among them."""
    errors: list[tuple[int, int, _CellError]] = []
    for j, conv in enumerate(converters):
        try:
            conv()
        except _CellError as e:
            errors.append((e.index, j, e))
    if errors:
        raise min(errors, key=lambda e: (e[0], e[1]))[2]


# --------------------------------------------------------------------------------------------
# CSV

_BOM = b"\xef\xbb\xbf"


def _csv_header(body: bytes) -> list[str]:
    end = body.find(b"\n")
    first = body if end < 0 else body[:end]
    try:
        text = first.decode("utf-8").rstrip("\r")
    except UnicodeDecodeError:
        raise PassValidationError("the CSV header is not valid UTF-8", line=1) from None
    fields = next(csv.reader([text]), [])
    if not fields or all(f == "" for f in fields):
        raise PassValidationError(
            "a CSV header row naming the columns is required on line 1 "
            f"(e.g. {','.join(REQUIRED_COLUMNS)})",
            line=1,
        )
    looks_data = [f for f in fields if _NUMBER_RE.fullmatch(f) or _ISO_RE.fullmatch(f)]
    if looks_data:
        raise PassValidationError(
            "line 1 must be a header naming the columns, but it holds data "
            f"({_show(looks_data[0])}); add a header such as {','.join(REQUIRED_COLUMNS)}",
            line=1,
        )
    return fields


def _parse_csv(body: bytes, opts: _Options) -> Telemetry:
    if body.startswith(_BOM):
        body = body[len(_BOM) :]
    header = _csv_header(body)
    _check_columns(header, line=1)
    try:
        return _parse_csv_fast(body, header, opts)
    except _FastPathError:
        return _parse_csv_slow(body, header, opts)


def _arrow_csv_type(name: str) -> pa.DataType:
    if name == "time":
        return pa.string()
    if name == "mode":
        return pa.dictionary(pa.int32(), pa.string())
    return pa.float64()


def _parse_csv_fast(body: bytes, header: list[str], opts: _Options) -> Telemetry:
    try:
        table = pacsv.read_csv(
            pa.BufferReader(body),
            read_options=pacsv.ReadOptions(
                column_names=header, skip_rows=1, use_threads=True, block_size=_CSV_BLOCK_BYTES
            ),
            parse_options=pacsv.ParseOptions(newlines_in_values=False),
            convert_options=pacsv.ConvertOptions(
                column_types={h: _arrow_csv_type(h) for h in header},
                null_values=[""],
                strings_can_be_null=False,
                quoted_strings_can_be_null=False,
                check_utf8=True,
            ),
        )
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, pa.ArrowTypeError):
        raise _FastPathError() from None
    n = table.num_rows
    if n > opts.max_samples:
        raise PassTooLarge(n, opts.max_samples)
    if n == 0 or any(table.column(h).null_count for h in header):
        raise _FastPathError()
    try:
        cols: dict[str, NDArray[np.float64]] = {}
        for h in header:
            if h not in ("time", "mode"):
                cols[h] = np.asarray(table.column(h).to_numpy(), dtype=np.float64)
        cols["time"], _ = _parse_time_strings(table.column("time").combine_chunks())
        mode = _Mode.from_arrow(table.column("mode"))
        return _build(cols, mode, opts, n)
    except _CellError:
        raise _FastPathError() from None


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


def _parse_csv_slow(body: bytes, header: list[str], opts: _Options) -> Telemetry:
    """The precise pass: Python ``csv`` records with physical lines, converted per block."""
    text = _decode_csv(body, header)
    reader = csv.reader(io.StringIO(text, newline=""), strict=True)
    ncol = len(header)
    lines = array("q")
    buf: list[list[str]] = [[] for _ in header]
    parts: dict[str, list[NDArray[np.float64]]] = {h: [] for h in header if h != "mode"}
    mode_parts: list[pa.Array] = []
    state: dict[str, str | None] = {"fmt": None}

    def flush() -> None:
        base = len(lines) - len(buf[0])
        if not buf[0]:
            return
        arrays = [pa.array(col, pa.string()) for col in buf]

        def conv(j: int) -> Callable[[], None]:
            name = header[j]

            def run() -> None:
                if name == "time":
                    vals, state["fmt"] = _parse_time_strings(arrays[j], state["fmt"])
                    parts["time"].append(vals)
                elif name == "mode":
                    mode_parts.append(arrays[j])
                else:
                    parts[name].append(_strings_to_float(arrays[j], name))

            return run

        try:
            _first_cell_error([conv(j) for j in range(ncol)])
        except _CellError as e:
            raise PassValidationError(
                e.message, row=base + e.index + 1, line=lines[base + e.index], column=e.column
            ) from None
        for col in buf:
            col.clear()

    try:
        next(reader, None)
        prev = reader.line_num
        for rec in reader:
            start = prev + 1
            prev = reader.line_num
            if not rec:
                continue
            if len(rec) != ncol:
                flush()
                row = len(lines) + 1
                if len(rec) < ncol:
                    raise PassValidationError(
                        f"expected {ncol} fields ({','.join(header)}), got {len(rec)}",
                        row=row,
                        line=start,
                        column=header[len(rec)],
                    )
                raise PassValidationError(
                    f"expected {ncol} fields ({','.join(header)}), got {len(rec)}",
                    row=row,
                    line=start,
                )
            if len(lines) >= opts.max_samples:
                raise PassTooLarge(len(lines) + 1, opts.max_samples, at_least=True)
            lines.append(start)
            for j in range(ncol):
                buf[j].append(rec[j])
            if len(buf[0]) >= _CSV_BLOCK_ROWS:
                flush()
    except csv.Error as e:
        raise PassValidationError(
            f"malformed CSV: {e}", row=len(lines) + 1, line=reader.line_num
        ) from None
    flush()
    n = len(lines)
    _check_count(n, opts)
    cols = {name: np.concatenate(p) for name, p in parts.items()}
    mode = _Mode.from_arrow(pa.chunked_array(mode_parts, pa.string()))
    try:
        return _build(cols, mode, opts, n)
    except _CellError as e:
        raise PassValidationError(
            e.message, row=e.index + 1, line=lines[e.index], column=e.column
        ) from None


# --------------------------------------------------------------------------------------------
# JSON


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise PassValidationError(f"duplicate column {k!r}", column=k)
        out[k] = v
    return out


def _json_kind(v: object) -> str:
    t = type(v)
    if t is float or t is int:
        return "number"
    if t is str:
        return "string"
    if v is None:
        return "null"
    return "other"


def _json_floats(values: list[Any], column: str, allow_bool: bool = False) -> NDArray[np.float64]:
    types = set(map(type, values))
    allowed = {int, float, bool} if allow_bool else {int, float}
    if types <= allowed:
        try:
            return np.array(values, dtype=np.float64)
        except OverflowError:
            for i, v in enumerate(values):
                if type(v) is int and abs(v) > 1.7e308:
                    raise _CellError(i, column, f"{_show(v)} is out of float64 range") from None
            raise
    for i, v in enumerate(values):
        if type(v) not in allowed:
            if v is None:
                raise _CellError(i, column, "empty cell (null)")
            what = "0 or 1" if allow_bool else "a number"
            raise _CellError(i, column, f"{_show(v)} is not {what}")
    raise AssertionError("unreachable")  # pragma: no cover


def _json_times(values: list[Any]) -> NDArray[np.float64]:
    types = set(map(type, values))
    first = _json_kind(values[0])
    if types <= {int, float}:
        return _json_floats(values, "time")
    if types == {str}:
        return _parse_time_strings(pa.array(values, pa.string()))[0]
    for i, v in enumerate(values):
        k = _json_kind(v)
        if k == "null":
            raise _CellError(i, "time", "empty cell (null)")
        if k == "other" or first not in ("number", "string"):
            bad = i if k == "other" else 0
            raise _CellError(bad, "time", f"{_show(values[bad])} is not a time")
        if k != first:
            raise _CellError(
                i,
                "time",
                f"{_show(v)} is {'Unix seconds' if k == 'number' else 'an ISO 8601 time'} but "
                f"row 1 is {'Unix seconds' if first == 'number' else 'an ISO 8601 time'} "
                "(mixed formats)",
            )
    raise AssertionError("unreachable")  # pragma: no cover


def _json_mode(values: list[Any]) -> _Mode:
    if set(map(type, values)) <= {str}:
        return _Mode.from_arrow(pa.array(values, pa.string()))
    for i, v in enumerate(values):
        if type(v) is not str:
            if v is None:
                raise _CellError(i, "mode", "empty cell (null)")
            raise _CellError(i, "mode", f"{_show(v)} is not a mode label (a string)")
    raise AssertionError("unreachable")  # pragma: no cover


def _check_lengths(lengths: dict[str, int]) -> int:
    n = lengths["time"]
    for name, ln in lengths.items():
        if ln != n:
            raise PassValidationError(
                f"column {name!r} has {ln} values but 'time' has {n}",
                row=min(ln, n) + 1,
                column=name,
            )
    return n


def _parse_json(body: bytes, opts: _Options) -> Telemetry:
    try:
        obj = json.loads(body, object_pairs_hook=_no_duplicates)
    except json.JSONDecodeError as e:
        raise PassValidationError(
            f"not valid JSON: {e.msg} (JSON line {e.lineno}, column {e.colno})"
        ) from None
    except UnicodeDecodeError:
        raise PassValidationError("the JSON body is not valid UTF-8") from None
    if not isinstance(obj, dict):
        raise PassValidationError(
            'a JSON pass is one object of columns: {"time": [...], "bx": [...], ...}'
        )
    _check_columns(list(obj), line=None)
    for name, v in obj.items():
        if not isinstance(v, list):
            raise PassValidationError(
                f"column {name!r} must be a JSON array, got {type(v).__name__}", column=name
            )
    n = _check_lengths({name: len(v) for name, v in obj.items()})
    _check_count(n, opts)
    cols: dict[str, NDArray[np.float64]] = {}
    holder: dict[str, _Mode] = {}

    def conv(name: str) -> Callable[[], None]:
        def run() -> None:
            values = obj[name]
            if name == "time":
                cols["time"] = _json_times(values)
            elif name == "mode":
                holder["mode"] = _json_mode(values)
            else:
                cols[name] = _json_floats(values, name, allow_bool=name == "mtq")

        return run

    try:
        _first_cell_error([conv(name) for name in obj])
        return _build(cols, holder["mode"], opts, n)
    except _CellError as e:
        raise PassValidationError(e.message, row=e.index + 1, column=e.column) from None


# --------------------------------------------------------------------------------------------
# NPZ and Parquet (bulk forms)


def _numpy_column(name: str, a: NDArray[Any]) -> NDArray[np.float64]:
    if a.dtype.kind in "fiu" or (name == "mtq" and a.dtype.kind == "b"):
        return np.asarray(a, dtype=np.float64)
    raise PassValidationError(
        f"column {name!r} has dtype {a.dtype}; a numeric array is required", column=name
    )


def _numpy_time(a: NDArray[Any]) -> NDArray[np.float64]:
    if a.dtype.kind in "fiu":
        return np.asarray(a, dtype=np.float64)
    if a.dtype.kind == "M":
        nat = np.isnat(a)
        if nat.any():
            raise _CellError(int(np.argmax(nat)), "time", "empty cell (NaT)")
        return ns_to_unix(a.astype("datetime64[ns]").astype(np.int64))
    if a.dtype.kind in "US":
        arr = pa.array(a.astype(str), pa.string())
        return _parse_time_strings(arr)[0]
    raise PassValidationError(
        f"column 'time' has dtype {a.dtype}; use float Unix seconds, datetime64 or ISO strings",
        column="time",
    )


def _parse_npz(body: bytes, opts: _Options) -> Telemetry:
    try:
        npz = np.load(io.BytesIO(body), allow_pickle=False)
    except Exception as e:  # numpy raises ValueError, OSError, zipfile errors ...
        raise PassValidationError(f"not a valid NPZ file: {e}") from None
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise PassValidationError("not an NPZ archive (a single .npy array was given)")
    with npz:
        names = list(npz.files)
        _check_columns(names, line=None)
        arrays: dict[str, NDArray[Any]] = {}
        for name in names:
            try:
                a = npz[name]
            except ValueError as e:
                raise PassValidationError(f"cannot read array: {e}", column=name) from None
            if a.ndim != 1:
                raise PassValidationError(
                    f"column {name!r} must be a 1-D array, got shape {a.shape}", column=name
                )
            arrays[name] = a
    n = _check_lengths({k: len(v) for k, v in arrays.items()})
    _check_count(n, opts)
    cols: dict[str, NDArray[np.float64]] = {}
    holder: dict[str, _Mode] = {}

    def conv(name: str) -> Callable[[], None]:
        def run() -> None:
            a = arrays[name]
            if name == "time":
                cols["time"] = _numpy_time(a)
            elif name == "mode":
                if a.dtype.kind not in "US":
                    raise PassValidationError(
                        f"column 'mode' has dtype {a.dtype}; strings are required", column="mode"
                    )
                holder["mode"] = _Mode.from_arrow(pa.array(a.astype(str), pa.string()))
            else:
                cols[name] = _numpy_column(name, a)

        return run

    try:
        _first_cell_error([conv(name) for name in names])
        return _build(cols, holder["mode"], opts, n)
    except _CellError as e:
        raise PassValidationError(e.message, row=e.index + 1, column=e.column) from None


def _parse_parquet(body: bytes, opts: _Options) -> Telemetry:
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(pa.BufferReader(body))
        names = list(pf.schema_arrow.names)
        _check_columns(names, line=None)
        n = int(pf.metadata.num_rows)
        _check_count(n, opts)
        table = pf.read()
    except (pa.ArrowException, OSError) as e:
        raise PassValidationError(f"not a valid Parquet file: {e}") from None
    cols: dict[str, NDArray[np.float64]] = {}
    holder: dict[str, _Mode] = {}

    def conv(name: str) -> Callable[[], None]:
        def run() -> None:
            col = table.column(name)
            if col.null_count:
                i = int(np.argmax(np.asarray(col.is_null().to_numpy(zero_copy_only=False))))
                raise _CellError(i, name, "empty cell (null)")
            typ = col.type
            if name == "time":
                if pa.types.is_timestamp(typ):
                    ns = col.cast(pa.timestamp("ns")).cast(pa.int64()).to_numpy()
                    cols["time"] = ns_to_unix(np.asarray(ns, dtype=np.int64))
                elif pa.types.is_string(typ) or pa.types.is_large_string(typ):
                    cols["time"] = _parse_time_strings(col.combine_chunks())[0]
                elif pa.types.is_integer(typ) or pa.types.is_floating(typ):
                    cols["time"] = np.asarray(col.to_numpy(), dtype=np.float64)
                else:
                    raise PassValidationError(
                        f"column 'time' has type {typ}; use float Unix seconds, a timestamp "
                        "or ISO 8601 strings",
                        column="time",
                    )
            elif name == "mode":
                ok = pa.types.is_string(typ) or pa.types.is_large_string(typ)
                if pa.types.is_dictionary(typ):
                    ok = pa.types.is_string(typ.value_type)
                if not ok:
                    raise PassValidationError(
                        f"column 'mode' has type {typ}; strings are required", column="mode"
                    )
                holder["mode"] = _Mode.from_arrow(col)
            else:
                numeric = pa.types.is_integer(typ) or pa.types.is_floating(typ)
                if not (numeric or (name == "mtq" and pa.types.is_boolean(typ))):
                    raise PassValidationError(
                        f"column {name!r} has type {typ}; a numeric column is required",
                        column=name,
                    )
                cols[name] = np.asarray(col.cast(pa.float64()).to_numpy(), dtype=np.float64)

        return run

    try:
        _first_cell_error([conv(name) for name in names])
        return _build(cols, holder["mode"], opts, n)
    except _CellError as e:
        raise PassValidationError(e.message, row=e.index + 1, column=e.column) from None


# --------------------------------------------------------------------------------------------
# export: vectorised formatting into byte matrices

_T2 = np.array([list(f"{i:02d}".encode()) for i in range(100)], dtype=np.uint8)
_T3 = np.array([list(f"{i:03d}".encode()) for i in range(1000)], dtype=np.uint8)


def _split_seconds(t: NDArray[np.float64], digits: int) -> tuple[Any, Any]:
    """Unix seconds to (whole seconds, fraction in units of 10**-digits), nearest unit."""
    s = np.floor(t)
    scale = 10**digits
    frac = np.rint((t - s) * scale).astype(np.int64)
    sec = s.astype(np.int64) + frac // scale
    return sec, frac % scale


def _check_time_range(t: NDArray[np.float64]) -> None:
    bad = ~((t >= T_MIN_UNIX) & (t < T_MAX_UNIX))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"time[{i}] = {t[i]!r} is outside 1900-2199 and cannot be written")


def _hms_table() -> NDArray[np.uint8]:
    sod = np.arange(86400)
    hh, rem = np.divmod(sod, 3600)
    mi, ss = np.divmod(rem, 60)
    tab = np.empty((86400, 8), dtype=np.uint8)
    tab[:, 0:2], tab[:, 3:5], tab[:, 6:8] = _T2[hh], _T2[mi], _T2[ss]
    tab[:, 2] = tab[:, 5] = 58
    return tab


_HMS = _hms_table()  # "HH:MM:SS" of every second of a day (691 kB)


def _iso_matrix(
    sec: NDArray[np.int64], frac: NDArray[np.int64], digits: int, out: Any = None
) -> Any:
    """``YYYY-MM-DDTHH:MM:SS[.fff...]Z`` as an (n, 20 + digits + (digits > 0)) byte matrix
    (written into ``out`` when given). The calendar date is computed once per run of equal
    days, the time of day by table."""
    n = sec.shape[0]
    width = 20 + (digits + 1 if digits else 0)
    mat = np.empty((n, width), dtype=np.uint8) if out is None else out
    days, sod = np.divmod(sec, 86400)
    starts = np.flatnonzero(np.concatenate([[True], days[1:] != days[:-1]])) if n else days[:0]
    runs = np.diff(np.append(starts, n))
    y, mo, d = _civil_from_days(days[starts])
    date = np.empty((starts.shape[0], 11), dtype=np.uint8)
    date[:, 0:2], date[:, 2:4] = _T2[y // 100], _T2[y % 100]
    date[:, 5:7], date[:, 8:10] = _T2[mo], _T2[d]
    date[:, 4] = date[:, 7] = 45
    date[:, 10] = 84
    mat[:, 0:11] = date[0] if starts.shape[0] == 1 else np.repeat(date, runs, axis=0)
    mat[:, 11:19] = _HMS[sod]
    if digits:
        mat[:, 19] = 46
        f = frac
        for g in range(digits // 3 - 1, -1, -1):
            f, low = np.divmod(f, 1000)
            mat[:, 20 + 3 * g : 23 + 3 * g] = _T3[low]
    mat[:, width - 1] = 90
    return mat


def _round3(x: NDArray[np.float64]) -> NDArray[np.int64]:
    """Nearest integer of x*1000 on the exact binary value, ties to even (as '%.3f')."""
    y = x * 1000.0
    m = np.rint(y)
    frac = np.abs(y - np.trunc(y))
    suspect = np.flatnonzero(np.abs(frac - 0.5) <= np.spacing(np.abs(y)))
    for i in suspect:  # rare: near-ties, decided exactly
        m[i] = float(Decimal(float(x[i])).scaleb(3).quantize(Decimal(1), ROUND_HALF_EVEN))
    return m.astype(np.int64)


def _slot_table(texts: Sequence[str]) -> NDArray[np.uint32]:
    """Texts of up to 4 ASCII bytes as little-endian uint32 'slots' (unused bytes are 0)."""
    raw = np.zeros((len(texts), 4), dtype=np.uint8)
    for i, t in enumerate(texts):
        raw[i, : len(t)] = list(t.encode())
    return raw.view("<u4").reshape(len(texts)).astype(np.uint32)


# Number text is assembled from 4-byte slots; 0 bytes are padding, dropped by _compact, so a
# group without leading zeros or an absent sign costs no branching.
_S3_FULL = _slot_table([f"{i:03d}" for i in range(1000)])
_S3_BARE = _slot_table([str(i) if i else "" for i in range(1000)])
_S3_BARE0 = _slot_table([str(i) for i in range(1000)])
_S_FRAC = _slot_table([f".{i:03d}" for i in range(1000)])
_S_COMMA, _S_MINUS = 44, 45 << 8


def _number_slots(x: NDArray[np.float64], column: str, lead: Any) -> NDArray[np.uint32]:
    """(n, groups + 2) uint32 slots of 3-decimal numbers: [lead byte, sign] [3-digit groups of
    the integer part, no leading zeros] [".ddd"]. ``lead`` is the first byte (e.g. a comma)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = x.shape[0]
    bad = ~(np.abs(x) < 1e12)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{column}[{i}] = {x[i]!r} cannot be written with 3 decimals")
    a = np.abs(_round3(x))
    if n and int(a.max()) < 2**31:
        a = a.astype(np.int32)
    ip, fp = np.divmod(a, 1000)
    groups = (len(str(int(ip.max()) if n else 0)) + 2) // 3
    out = np.empty((n, groups + 2), dtype=np.uint32)
    out[:, 0] = np.where(np.signbit(x), _S_MINUS, 0).astype(np.uint32) | np.uint32(lead)
    lows = []
    v = ip
    for _ in range(groups):
        v, low = np.divmod(v, 1000)
        lows.append(low)
    started = np.zeros(n, dtype=bool)
    for j, g in enumerate(range(groups - 1, -1, -1)):
        low = lows[g]
        bare = _S3_BARE0[low] if g == 0 else _S3_BARE[low]
        out[:, 1 + j] = np.where(started, _S3_FULL[low], bare) if j else bare
        started |= low > 0
    out[:, groups + 1] = _S_FRAC[fp]
    return out


def _compact(mat: NDArray[np.uint8]) -> bytes:
    return bytes(mat[mat != 0].tobytes())


def _check_samples(
    time_unix: ArrayLike, b_nT: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t = np.asarray(time_unix, dtype=np.float64)
    b = np.asarray(b_nT, dtype=np.float64)
    if t.ndim != 1 or b.shape != (t.shape[0], 3):
        raise ValueError(f"time_unix must be (N,) and b_nT (N, 3); got {t.shape}, {b.shape}")
    _check_time_range(t)
    return t, b


def iter_samples_csv(
    time_unix: ArrayLike, b_nT: ArrayLike, *, header: bool = True, chunk_rows: int = 65536
) -> Iterator[bytes]:
    """Stream ``time,bx,by,bz`` CSV: ISO 8601 UTC times rounded to the millisecond
    (``2026-03-20T00:00:00.000Z``), field values in nT with exactly 3 decimals (as Python's
    ``format(v, '.3f')``), ``\\n`` line ends, ``chunk_rows`` rows per yielded chunk."""
    t, b = _check_samples(time_unix, b_nT)
    if chunk_rows < 1:
        raise ValueError("chunk_rows must be positive")
    head = b"time,bx,by,bz\n" if header else b""
    if t.shape[0] == 0:
        if head:
            yield head
        return
    for lo in range(0, t.shape[0], chunk_rows):
        hi = min(lo + chunk_rows, t.shape[0])
        n = hi - lo
        nums = [_number_slots(b[lo:hi, j], c, _S_COMMA) for j, c in enumerate(_B_COLUMNS)]
        width = 6 + sum(p.shape[1] for p in nums) + 1
        row = np.empty((n, width), dtype=np.uint32)
        sec, ms = _split_seconds(t[lo:hi], 3)
        _iso_matrix(sec, ms, 3, out=row[:, :6].view(np.uint8))
        k = 6
        for p in nums:
            row[:, k : k + p.shape[1]] = p
            k += p.shape[1]
        row[:, k] = 10
        yield head + _compact(row.view(np.uint8))
        head = b""


def iter_samples_json(
    time_unix: ArrayLike, b_nT: ArrayLike, *, chunk_rows: int = 65536
) -> Iterator[bytes]:
    """Stream one columnar JSON object ``{"time":[...],"bx":[...],"by":[...],"bz":[...]}``;
    the concatenated chunks are valid JSON. Same number and time formats as
    :func:`iter_samples_csv`."""
    t, b = _check_samples(time_unix, b_nT)
    if chunk_rows < 1:
        raise ValueError("chunk_rows must be positive")
    n_all = t.shape[0]
    for k, name in enumerate(("time", *_B_COLUMNS)):
        opening = ("{" if k == 0 else "],") + f'"{name}":['
        yield opening.encode()
        for lo in range(0, n_all, chunk_rows):
            hi = min(lo + chunk_rows, n_all)
            n = hi - lo
            lead = np.full(n, _S_COMMA, dtype=np.uint32)
            if lo == 0:
                lead[0] = 0  # no comma before a column's first element
            if name == "time":
                mat = np.zeros((n, 28), dtype=np.uint8)
                mat[:, 0] = lead
                mat[:, 1] = mat[:, 26] = 34
                sec, ms = _split_seconds(t[lo:hi], 3)
                _iso_matrix(sec, ms, 3, out=mat[:, 2:26])
                yield _compact(mat)
            else:
                yield _compact(_number_slots(b[lo:hi, k - 1], name, lead).view(np.uint8))
    yield b"]}"


def _iso_exact(t: NDArray[np.float64]) -> NDArray[np.uint8]:
    """Exact ISO times: the fewest of 3/6/9 fraction digits that parse back to every value."""
    bits = t.view(np.uint64)
    for digits in (3, 6, 9):
        sec, frac = _split_seconds(t, digits)
        back = sec_ns_to_unix(sec, frac * 10 ** (9 - digits))
        if np.array_equal(back.view(np.uint64), bits):
            return np.asarray(_iso_matrix(sec, frac, digits))
    bad = int(np.argmax(back.view(np.uint64) != bits))
    raise ValueError(
        f"time[{bad}] = {t[bad]!r} has no exact nanosecond ISO form; use time_format='unix'"
    )


def _matrix_to_strings(mat: NDArray[np.uint8]) -> pa.Array:
    n, w = mat.shape
    offsets = pa.py_buffer((np.arange(n + 1, dtype=np.int32) * w).tobytes())
    return pa.Array.from_buffers(pa.string(), n, [None, offsets, pa.py_buffer(mat.tobytes())])


def _csv_quote(label: str) -> str:
    if any(c in label for c in ',"\r\n'):
        return '"' + label.replace('"', '""') + '"'
    return label


def write_pass_csv(tm: Telemetry, *, time_format: Literal["iso", "unix"] = "iso") -> bytes:
    """The pass CSV of ``tm`` (header first; optional columns written when present).

    Floats use the shortest text that parses back to the same float64 (Arrow's formatter), so
    :func:`parse_pass` returns ``tm`` bit for bit (quaternions must already be unit norm).
    ``time_format="iso"`` writes exact ISO 8601 UTC with 3, 6 or 9 fraction digits (the fewest
    that are exact for the whole column; ValueError when even nanoseconds are not, i.e. before
    1970-04-08); ``"unix"`` writes Unix seconds.
    """
    if time_format not in ("iso", "unix"):
        raise ValueError("time_format must be 'iso' or 'unix'")
    n = len(tm)
    names: list[str] = ["time", "bx", "by", "bz", "mode"]
    floats: dict[str, NDArray[np.float64]] = {
        "bx": tm.b_nT[:, 0],
        "by": tm.b_nT[:, 1],
        "bz": tm.b_nT[:, 2],
    }
    if tm.quat_wxyz is not None:
        names += list(QUATERNION_COLUMNS)
        floats.update({c: tm.quat_wxyz[:, j] for j, c in enumerate(QUATERNION_COLUMNS)})
    if tm.r_km is not None and tm.v_km_s is not None:
        names += list(EPHEMERIS_COLUMNS)
        floats.update({c: tm.r_km[:, j] for j, c in enumerate(EPHEMERIS_COLUMNS[:3])})
        floats.update({c: tm.v_km_s[:, j] for j, c in enumerate(EPHEMERIS_COLUMNS[3:])})
    if tm.mtq is not None:
        names.append("mtq")
    if tm.temperature_C is not None:
        names.append("temperature")
        floats["temperature"] = tm.temperature_C
    for k in sorted(tm.hk):
        names.append(k)
        floats[k] = tm.hk[k]
    head = (",".join(names) + "\n").encode()
    if n == 0:
        return head
    t = tm.time_unix
    _check_time_range(t)
    for name, a in floats.items():
        if not np.all(np.isfinite(a)):
            raise ValueError(f"column {name!r} holds NaN or inf, which a pass cannot carry")
    columns: list[pa.Array] = []
    for name in names:
        if name == "time":
            if time_format == "iso":
                columns.append(_matrix_to_strings(_iso_exact(t)))
            else:
                columns.append(pc.cast(pa.array(t), pa.string()))
        elif name == "mode":
            labels, run_codes, run_lengths = mode_runs(tm.mode)
            quoted = pa.array([_csv_quote(s) for s in labels], pa.string())
            columns.append(pc.take(quoted, pa.array(np.repeat(run_codes, run_lengths))))
        elif name == "mtq":
            assert tm.mtq is not None
            columns.append(pc.take(pa.array(["0", "1"]), pa.array(tm.mtq.astype(np.int8))))
        else:
            columns.append(pc.cast(pa.array(np.ascontiguousarray(floats[name])), pa.string()))
    lines = pc.binary_join_element_wise(*columns, ",")
    joined = pc.binary_join_element_wise(lines, pa.scalar("\n"), "")
    offsets, data = _string_matrix_parts(joined)
    return head + bytes(data[offsets[0] : offsets[-1]].tobytes())
