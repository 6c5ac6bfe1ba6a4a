"""Export: the pass CSV (round-trip exact) and the ``time,bx,by,bz`` streams (CSV and JSON).

:func:`write_pass_csv` writes the pass format so that parsing it returns the pass bit for bit.
:func:`iter_samples_csv` and :func:`iter_samples_json` stream ``time,bx,by,bz``: ISO 8601 UTC
times rounded to the millisecond; values rounded to 3 decimals exactly as Python's
``format(v, '.3f')`` (correctly rounded, ties to even on the binary value, ``-0.000`` for small
negatives), formatted with vectorised numpy byte matrices, never a Python loop per sample.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from decimal import ROUND_HALF_EVEN, Decimal
from typing import Any, Literal

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from numpy.typing import ArrayLike, NDArray

from app.storage.codec import mode_runs
from calib_core import EPHEMERIS_COLUMNS, ONBOARD_COLUMNS, QUATERNION_COLUMNS, Telemetry

from .checks import B_COLUMNS
from .times import T_MAX_UNIX, T_MIN_UNIX, civil_from_days, sec_ns_to_unix, string_matrix_parts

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
    y, mo, d = civil_from_days(days[starts])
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
    time_unix: ArrayLike, b_nT: ArrayLike, width: int = 3
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    t = np.asarray(time_unix, dtype=np.float64)
    b = np.asarray(b_nT, dtype=np.float64)
    if t.ndim != 1 or b.shape != (t.shape[0], width):
        raise ValueError(f"time_unix must be (N,) and b_nT (N, {width}); got {t.shape}, {b.shape}")
    _check_time_range(t)
    return t, b


def iter_samples_csv(
    time_unix: ArrayLike,
    b_nT: ArrayLike,
    *,
    header: bool = True,
    chunk_rows: int = 65536,
    columns: Sequence[str] = B_COLUMNS,
) -> Iterator[bytes]:
    """Stream ``time,bx,by,bz`` CSV: ISO 8601 UTC times rounded to the millisecond
    (``2026-03-20T00:00:00.000Z``), field values in nT with exactly 3 decimals (as Python's
    ``format(v, '.3f')``), ``\\n`` line ends, ``chunk_rows`` rows per yielded chunk.
    ``columns`` names the value columns (``b_nT`` is (N, len(columns)))."""
    t, b = _check_samples(time_unix, b_nT, len(columns))
    if chunk_rows < 1:
        raise ValueError("chunk_rows must be positive")
    head = (",".join(("time", *columns)) + "\n").encode() if header else b""
    if t.shape[0] == 0:
        if head:
            yield head
        return
    for lo in range(0, t.shape[0], chunk_rows):
        hi = min(lo + chunk_rows, t.shape[0])
        n = hi - lo
        nums = [_number_slots(b[lo:hi, j], c, _S_COMMA) for j, c in enumerate(columns)]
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
    time_unix: ArrayLike,
    b_nT: ArrayLike,
    *,
    chunk_rows: int = 65536,
    columns: Sequence[str] = B_COLUMNS,
) -> Iterator[bytes]:
    """Stream one columnar JSON object ``{"time":[...],"bx":[...],"by":[...],"bz":[...]}``;
    the concatenated chunks are valid JSON. Same number and time formats as
    :func:`iter_samples_csv`."""
    t, b = _check_samples(time_unix, b_nT, len(columns))
    if chunk_rows < 1:
        raise ValueError("chunk_rows must be positive")
    n_all = t.shape[0]
    for k, name in enumerate(("time", *columns)):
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
    if tm.onboard_bias_nT is not None:
        names += list(ONBOARD_COLUMNS)
        floats.update({c: tm.onboard_bias_nT[:, j] for j, c in enumerate(ONBOARD_COLUMNS)})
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
    offsets, data = string_matrix_parts(joined)
    return head + bytes(data[offsets[0] : offsets[-1]].tobytes())
