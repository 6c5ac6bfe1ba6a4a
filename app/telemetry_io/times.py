"""Time cells: exact ISO 8601 and Unix-seconds parsing to float64 Unix seconds (UTC).

ISO 8601 times are parsed exactly to integer nanoseconds, vectorised per layout (length,
fraction digits, zone form), then rounded once to the nearest float64 Unix second; Unix seconds
are Arrow's float64 parse. One format per column, decided by its first row. Calendar
arithmetic: H. Hinnant, "chrono-Compatible Low-Level Date Algorithms" (2013).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import NDArray

from .cells import ISO_RE, NUMBER_RE, first_cast_failure, first_empty
from .errors import CellError, show

#: Earliest and latest accepted sample time (Unix seconds): 1900-01-01 and 2200-01-01 UTC.
T_MIN_UNIX = -2_208_988_800.0
T_MAX_UNIX = 7_258_118_400.0

_DAYS_IN_MONTH = np.array([0, 31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31], dtype=np.int64)


def days_from_civil(y: NDArray[np.int64], m: NDArray[np.int64], d: NDArray[np.int64]) -> Any:
    """Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant, "chrono-Compatible
    Low-Level Date Algorithms", 2013)."""
    y = y - (m <= 2)
    era = np.floor_divide(y, 400)
    yoe = y - era * 400
    doy = (153 * (m + np.where(m > 2, -3, 9)) + 2) // 5 + d - 1
    doe = yoe * 365 + yoe // 4 - yoe // 100 + doy
    return era * 146097 + doe - 719468


def civil_from_days(z: NDArray[np.int64]) -> tuple[Any, Any, Any]:
    """Inverse of :func:`days_from_civil` (same source)."""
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


#: Rows converted at once by the time parsers (bounds their temporaries to a few MB).
BLOCK_ROWS = 1 << 16


def ns_to_unix(ns: NDArray[Any]) -> NDArray[np.float64]:
    """Integer nanoseconds since 1970 (any integer or ``datetime64`` dtype, converted per block
    of :data:`BLOCK_ROWS`) to float64 Unix seconds (see :func:`sec_ns_to_unix`)."""
    out = np.empty(len(ns), dtype=np.float64)
    for lo in range(0, len(ns), BLOCK_ROWS):
        block = ns[lo : lo + BLOCK_ROWS]
        if block.dtype.kind == "M":
            block = block.astype("datetime64[ns]").view(np.int64)
        block = np.asarray(block, dtype=np.int64)
        s, r = np.divmod(block, 1_000_000_000)
        out[lo : lo + len(block)] = sec_ns_to_unix(s, r)
    return out


def string_matrix_parts(arr: pa.Array) -> tuple[NDArray[np.int64], NDArray[np.uint8]]:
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
    m = ISO_RE.fullmatch(s)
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


def _digits(m: NDArray[np.uint8], cols: Sequence[int]) -> tuple[Any, Any]:
    """Integer value of the digit columns of a byte matrix and a per-row 'all digits' mask."""
    ok = np.ones(m.shape[0], dtype=bool)
    v = np.zeros(m.shape[0], dtype=np.int32)
    for c in cols:
        d = m[:, c] - np.uint8(48)
        ok &= d < 10
        v = v * 10 + d
    return v, ok


def _iso_minutes(head: NDArray[np.uint8]) -> tuple[Any, Any, Any]:
    """``YYYY-MM-DDTHH:MM`` prefixes (m, 16) to (layout_ok, Unix seconds of the minute,
    range_code)."""
    year, ok_y = _digits(head, (0, 1, 2, 3))
    month, ok_mo = _digits(head, (5, 6))
    day, ok_d = _digits(head, (8, 9))
    hour, ok_h = _digits(head, (11, 12))
    minute, ok_mi = _digits(head, (14, 15))
    sep = head[:, 10]
    ok_run = ok_y & ok_mo & ok_d & ok_h & ok_mi
    ok_run &= (head[:, 4] == 45) & (head[:, 7] == 45) & (head[:, 13] == 58)
    ok_run &= (sep == 84) | (sep == 116) | (sep == 32)
    y, m = year.astype(np.int64), month.astype(np.int64)
    leap = (y % 4 == 0) & ((y % 100 != 0) | (y % 400 == 0))
    mclip = np.clip(m, 1, 12)
    dim = _DAYS_IN_MONTH[mclip] + ((mclip == 2) & leap)
    rcode = np.zeros(head.shape[0], dtype=np.int64)
    rcode[minute > 59] = 4
    rcode[hour > 23] = 3
    rcode[(day < 1) | (day > dim)] = 2
    rcode[(m < 1) | (m > 12)] = 1
    rcode[(y < 1900) | (y >= 2200)] = 7
    days = days_from_civil(y, mclip, np.clip(day, 1, 31).astype(np.int64))
    base = np.where(rcode == 0, days * 86400 + hour * 3600 + minute * 60, 0)
    return ok_run, base, rcode


def _iso_zone(mat: NDArray[np.uint8], zpos: int, kind: int) -> tuple[Any, Any, Any]:
    """The zone at byte ``zpos`` (layout ``kind`` of :func:`_iso_layout`): (ok, offset to add
    to the local second of day, out-of-range mask)."""
    n = mat.shape[0]
    if kind == 0:
        return np.ones(n, dtype=bool), 0, np.zeros(n, dtype=bool)
    if kind == 1:
        return (mat[:, zpos] == 90) | (mat[:, zpos] == 122), 0, np.zeros(n, dtype=bool)
    sign_byte = mat[:, zpos]
    ok = (sign_byte == 43) | (sign_byte == 45)
    zh, ok_zh = _digits(mat, (zpos + 1, zpos + 2))
    zm = np.zeros_like(zh)
    ok &= ok_zh
    if kind == 3:
        zm, ok_zm = _digits(mat, (zpos + 3, zpos + 4))
        ok &= ok_zm
    elif kind == 4:
        ok &= mat[:, zpos + 3] == 58
        zm, ok_zm = _digits(mat, (zpos + 4, zpos + 5))
        ok &= ok_zm
    shift = -np.where(sign_byte == 45, -1, 1).astype(np.int32) * (zh * 3600 + zm * 60)
    return ok, shift, (zh > 23) | (zm > 59)


def _iso_fraction(mat: NDArray[np.uint8], nfrac: int) -> tuple[Any, Any, Any]:
    """``.fff...`` at byte 19: (ok, nanoseconds, carry into the second)."""
    ok = mat[:, 19] == 46
    k = min(nfrac, 9)
    frac, ok_f = _digits(mat, range(20, 20 + k))
    frac_ns = frac.astype(np.int64) * 10 ** (9 - k)
    carry = np.zeros(mat.shape[0], dtype=np.int64)
    if nfrac > 9:
        _, ok_rest = _digits(mat, range(29, 20 + nfrac))
        ok &= ok_rest
        up = mat[:, 29] >= 53  # round the nanosecond half up on the 10th digit
        frac_ns += up
        carry = (frac_ns >= 1_000_000_000).astype(np.int64)
        frac_ns -= carry * 1_000_000_000
    return ok & ok_f, frac_ns, carry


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
    ok_run, base, rcode = _iso_minutes(mat[starts, :16])
    # per row: ":SS[.fff...][zone]"
    ok = np.repeat(ok_run, runs)
    ok &= mat[:, 16] == 58
    second, ok_s = _digits(mat, (17, 18))
    ok &= ok_s
    ok_z, shift, bad_zone = _iso_zone(mat, 19 + (nfrac + 1 if nfrac else 0), kind)
    ok &= ok_z
    code = np.zeros(n, dtype=np.int64)
    code[bad_zone] = 6
    code[second > 59] = 5
    rfull = np.repeat(rcode, runs)
    code = np.where(rfull != 0, rfull, code)
    sec = np.repeat(base, runs) + (second + shift)
    frac_ns = np.zeros(n, dtype=np.int64)
    if nfrac:
        ok_f, frac_ns, carry = _iso_fraction(mat, nfrac)
        ok &= ok_f
        sec = sec + carry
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


#: The ``Z`` layouts :func:`utc_iso_ns` hands to Arrow, by byte length: none or 1-9 fraction
#: digits, ``T`` or a space between date and time.
_UTC_LENGTHS = frozenset({20, *range(22, 31)})
_TS_NS_UTC = pa.timestamp("ns", tz="UTC")
_NS_MIN = int(T_MIN_UNIX) * 1_000_000_000
_NS_MAX = int(T_MAX_UNIX) * 1_000_000_000


def utc_iso_ns(arr: pa.Array) -> NDArray[np.int64] | None:
    """Integer nanoseconds of a string array (no nulls) whose every cell has one length and
    the layout ``YYYY-MM-DD[T ]HH:MM:SS[.f{1,9}]Z``, or None when any cell is otherwise.

    The length and the final ``Z`` are checked here. With them, Arrow's ISO 8601 cast (which
    releases the GIL) takes its date-and-time-with-seconds branch, which checks every
    separator, that every other byte is a digit, and that month, day, hour, minute and second
    are in range (leap seconds rejected), as the exact parser does; the years are checked
    against 1900-2199 on the result. Any failure gives None, and the caller parses the cells
    exactly (same values, and the precise error). The two are compared cell for cell in the
    tests.
    """
    n = len(arr)
    if n == 0 or arr.null_count:
        return None
    offsets, data = string_matrix_parts(arr)
    o0 = int(offsets[0])
    width = int(offsets[1]) - o0
    if width not in _UTC_LENGTHS or int(offsets[-1]) - o0 != n * width:
        return None
    if not bool(np.all(data[o0 + width - 1 : o0 + n * width : width] == 90)):  # "Z"
        return None
    try:
        ns = pc.cast(arr, _TS_NS_UTC).cast(pa.int64()).to_numpy(zero_copy_only=False)
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
        return None
    ns = np.asarray(ns, dtype=np.int64)
    if int(ns.min()) < _NS_MIN or int(ns.max()) >= _NS_MAX:
        return None
    return ns


def _iso_to_unix(arr: pa.Array, column: str = "time") -> NDArray[np.float64]:
    """Exact ISO 8601 parse of a string array (no nulls) to float64 Unix seconds (UTC), per
    block of :data:`BLOCK_ROWS` rows (in order: the first block with a bad row reports it);
    the common ``Z`` layouts through :func:`utc_iso_ns` first."""
    ns = utc_iso_ns(arr)
    if ns is not None:
        return ns_to_unix(ns)
    out = np.empty(len(arr), dtype=np.float64)
    for lo in range(0, len(arr), BLOCK_ROWS):
        block = arr.slice(lo, BLOCK_ROWS)
        try:
            out[lo : lo + len(block)] = sec_ns_to_unix(*iso_sec_ns(block, column))
        except CellError as e:
            raise CellError(lo + e.index, e.column, e.message) from None
    return out


def iso_sec_ns(arr: pa.Array, column: str) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Exact ISO 8601 parse of a string array (no nulls): (whole Unix seconds, nanoseconds
    0..999,999,999) of each cell (UTC).

    Vectorised per layout (length, fraction digits, zone form): the first unparsed row gives a
    template, every row of that length is checked against it and parsed at once, and so on.
    """
    offsets, data = string_matrix_parts(arr)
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
            msg = f"{show(s)} is not an ISO 8601 time"
            if NUMBER_RE.fullmatch(s):
                msg = f"{show(s)} is Unix seconds but row 1 is an ISO 8601 time (mixed formats)"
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
                text = show(arr[row].as_py())
                first_bad = (row, f"{text} is not a valid time: {_RANGE_MESSAGES[int(code[j])]}")
        uniform = False
        if pending[r]:  # the template always matches itself; guard against a loop
            first_bad = (r, f"{show(s)} is not an ISO 8601 time")
            break
        rest = np.flatnonzero(pending[r:])
        if rest.size == 0:
            break
        r += int(rest[0])
    if first_bad is not None:
        raise CellError(first_bad[0], column, first_bad[1])
    return sec_out, ns_out


def parse_time_chunks(col: pa.ChunkedArray) -> NDArray[np.float64]:
    """:func:`parse_time_strings` of a chunked string column, chunk by chunk (no combined
    copy); a CellError names the row of the whole column."""
    out = np.empty(len(col), dtype=np.float64)
    fmt: str | None = None
    lo = 0
    for chunk in col.chunks:
        if len(chunk) == 0:
            continue
        try:
            out[lo : lo + len(chunk)], fmt = parse_time_strings(chunk, fmt)
        except CellError as e:
            raise CellError(lo + e.index, e.column, e.message) from None
        lo += len(chunk)
    return out


def parse_time_strings(
    arr: pa.Array, fmt: str | None = None, column: str = "time"
) -> tuple[NDArray[np.float64], str]:
    """Times from strings: format decided by the first row (or ``fmt``), one per column."""
    i = first_empty(arr)
    if i is not None:
        raise CellError(i, column, "empty cell")
    if len(arr) == 0:
        return np.empty(0, dtype=np.float64), fmt or "unix"
    if fmt is None:
        fmt = "unix" if NUMBER_RE.fullmatch(arr[0].as_py()) else "iso"
    if fmt == "unix":
        try:
            out = pc.cast(arr, pa.float64())
        except (pa.ArrowInvalid, pa.ArrowNotImplementedError):
            i = first_cast_failure(arr, pa.float64())
            s = arr[i].as_py()
            if ISO_RE.fullmatch(s):
                msg = f"{show(s)} is an ISO 8601 time but row 1 is Unix seconds (mixed formats)"
            else:
                msg = f"{show(s)} is not a time (Unix seconds, as in row 1)"
            raise CellError(i, column, msg) from None
        return np.asarray(out.to_numpy(zero_copy_only=False), dtype=np.float64), fmt
    return _iso_to_unix(arr, column), fmt
