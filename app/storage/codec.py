"""Compressed columnar storage of one pass's samples, exact to the bit.

``encode_telemetry`` / ``decode_telemetry`` round-trip every column of a
:class:`calib_core.telemetry.Telemetry` bit for bit (``Telemetry.equals``; the ``extra`` dict is
not stored). ``content_hash`` is a sha256 over a canonical serialisation of the columns, so the
same samples give the same hash whatever the upload format was.

Byte format, version 2 (all integers little-endian; version 1 is the same without ``hk_*`` and
``ob_*`` columns and is still read)::

    header     magic "MBTC" | u8 version = 2 | u8 flags = 0 | u16 ncols | u64 nrows
               | u32 directory bytes
    directory  ncols entries, in payload order:
               u8 name length | name (ASCII: time bx by bz mode qw qx qy qz x y z vx vy vz mtq
               temperature ob_x ob_y ob_z, then the hk_<name> columns sorted by name) | u8 codec
               | u8 decimals | u8 order | u8 planes | u32 aux
               | u64 raw bytes | u64 stored bytes | order x u64 heads
    payloads   one zstandard frame (with content checksum) per column, ``stored bytes`` each

Codecs:

- ``1 BITS``  float64 column stored as its IEEE bit patterns ``u`` (uint64).
- ``2 DECIMAL`` float64 column whose every value equals ``float(m) / 10**decimals`` for an
  integer ``m`` (int64), checked bit for bit at encode time; ``m`` is stored. ``decimals`` is the
  smallest k in 0..9 that works; otherwise BITS is used.

  Both then take ``order`` (0, 1 or 2) modular (mod 2**64) differences of the integers, chosen
  per column from a sample (regular times become zeros, a smooth field small numbers). The first
  ``order`` values of the successive difference levels are the ``heads``; the remaining
  ``nrows - order`` values are zigzag-mapped (``(d << 1) ^ (d >> 63)``), and only the low
  ``planes`` bytes of each are kept, byte-shuffled: plane 0 holds every value's least
  significant byte, then plane 1, ... (``planes`` may be 0 when all differences are 0).
- ``3 MODE_RLE`` the mode labels: ``aux`` is the numpy ``<U`` width; payload u32 nlabels,
  nlabels x (u32 UTF-8 length, bytes), u64 nruns, nruns x u32 label code, nruns x u64 run length.
- ``4 BOOL``  ``mtq``: numpy ``packbits`` (big bit order) of the booleans.

Version 1 (the same layout without the ``ob_*`` columns) still decodes. Decoding reverses
each step; a wrong magic, an unknown version or codec, or a checksum or size
mismatch raises ``ValueError``.
"""

from __future__ import annotations

import hashlib
import struct
from concurrent.futures import Executor
from typing import Any

import numpy as np
import zstandard
from numpy.typing import NDArray

from calib_core import (
    ALL_COLUMNS,
    EPHEMERIS_COLUMNS,
    HK_PREFIX,
    ONBOARD_COLUMNS,
    QUATERNION_COLUMNS,
    Telemetry,
)

__all__ = [
    "FORMAT_VERSION",
    "Runs",
    "canonical_columns",
    "content_hash",
    "decode_telemetry",
    "describe_blob",
    "encode_columns",
    "encode_telemetry",
    "hash_columns",
    "mode_runs",
]

MAGIC = b"MBTC"
FORMAT_VERSION = 2
#: the fixed column names each version may hold (version 2 also any ``hk_<name>``)
_VERSION_COLUMNS = {
    1: frozenset(ALL_COLUMNS) - frozenset(ONBOARD_COLUMNS),
    2: frozenset(ALL_COLUMNS),
}
_HEADER = struct.Struct("<4sBBHQI")
_ENTRY = struct.Struct("<BBBBIQQ")
_BITS, _DECIMAL, _MODE_RLE, _BOOL = 1, 2, 3, 4
_ZSTD_LEVEL = 3
_MAX_DECIMALS = 9
_U64 = np.dtype("<u8")


# --------------------------------------------------------------------------------------------
# the telemetry's columns


def canonical_columns(tm: Telemetry, pool: Executor | None = None) -> dict[str, NDArray[Any]]:
    """The present columns of ``tm`` by pass-format name, in canonical order (``ALL_COLUMNS``),
    contiguous: what :func:`encode_columns` and :func:`hash_columns` read (make them once
    for both). ``pool``: the copies of the (n, k) groups' columns are made as its tasks."""
    out: dict[str, NDArray[Any]] = {"time": tm.time_unix}
    for j, c in enumerate(("bx", "by", "bz")):
        out[c] = tm.b_nT[:, j]
    out["mode"] = tm.mode
    if tm.quat_wxyz is not None:
        for j, c in enumerate(QUATERNION_COLUMNS):
            out[c] = tm.quat_wxyz[:, j]
    if tm.r_km is not None and tm.v_km_s is not None:
        for j, c in enumerate(EPHEMERIS_COLUMNS[:3]):
            out[c] = tm.r_km[:, j]
        for j, c in enumerate(EPHEMERIS_COLUMNS[3:]):
            out[c] = tm.v_km_s[:, j]
    if tm.mtq is not None:
        out["mtq"] = tm.mtq
    if tm.temperature_C is not None:
        out["temperature"] = tm.temperature_C
    if tm.onboard_bias_nT is not None:
        for j, c in enumerate(ONBOARD_COLUMNS):
            out[c] = tm.onboard_bias_nT[:, j]
    names = [c for c in ALL_COLUMNS if c in out] + sorted(tm.hk)
    arrays = [out[c] if c in out else tm.hk[c] for c in names]
    if pool is None:
        return {c: np.ascontiguousarray(a) for c, a in zip(names, arrays, strict=True)}
    copies = [pool.submit(np.ascontiguousarray, a) for a in arrays]
    return {c: f.result() for c, f in zip(names, copies, strict=True)}


def _telemetry(cols: dict[str, NDArray[Any]], n: int) -> Telemetry:
    def stack(names: tuple[str, ...]) -> NDArray[np.float64] | None:
        if names[0] not in cols:
            return None
        return np.column_stack([cols[c] for c in names]) if n else np.empty((0, len(names)))

    b = stack(("bx", "by", "bz"))
    assert b is not None
    return Telemetry(
        time_unix=cols["time"],
        b_nT=b,
        mode=cols["mode"],
        quat_wxyz=stack(QUATERNION_COLUMNS),
        r_km=stack(EPHEMERIS_COLUMNS[:3]),
        v_km_s=stack(EPHEMERIS_COLUMNS[3:]),
        mtq=cols.get("mtq"),
        temperature_C=cols.get("temperature"),
        hk={k: v for k, v in cols.items() if k.startswith(HK_PREFIX)},
        onboard_bias_nT=stack(ONBOARD_COLUMNS),
    )


#: :func:`mode_runs` of a mode column (passed on by a caller that has made it already)
Runs = tuple[list[str], NDArray[np.int64], NDArray[np.int64]]


def mode_runs(mode: NDArray[np.str_]) -> Runs:
    """Run-length form of mode labels: (labels in first-appearance order, label code of each
    run, length of each run). ``np.repeat(np.array(labels)[codes], lengths)`` restores them."""
    n = mode.shape[0]
    if n == 0:
        return [], np.empty(0, np.int64), np.empty(0, np.int64)
    starts = np.flatnonzero(np.concatenate([[True], mode[1:] != mode[:-1]]))
    lengths = np.diff(np.append(starts, n)).astype(np.int64)
    run_values = mode[starts]
    uniq, first, inverse = np.unique(run_values, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    labels = [str(s) for s in uniq[order]]
    return labels, rank[inverse].astype(np.int64), lengths


# --------------------------------------------------------------------------------------------
# integer transforms (uint64, modular)


def _zigzag(d: NDArray[np.uint64]) -> NDArray[np.uint64]:
    s = d.view(np.int64)
    z = np.left_shift(s, np.int64(1))
    z ^= np.right_shift(s, np.int64(63))
    return z.view(np.uint64)


def _unzigzag(z: NDArray[np.uint64]) -> NDArray[np.uint64]:
    return (z >> np.uint64(1)) ^ (np.uint64(0) - (z & np.uint64(1)))


def _diff_cost(u: NDArray[np.uint64], order: int) -> float:
    """Mean bit length of the zigzagged order-th differences on a sample of short blocks."""
    n = u.shape[0]
    block, nblocks = 256, 32
    if n <= block * nblocks:
        samples = [u]
    else:
        starts = np.linspace(0, n - block, nblocks).astype(np.int64)
        samples = [u[s : s + block] for s in starts]
    total, count = 0.0, 0
    for s in samples:
        d = s
        for _ in range(order):
            d = d[1:] - d[:-1]
        if d.size == 0:
            continue
        z = _zigzag(d).astype(np.float64)
        total += float(np.sum(np.log2(z + 1.0)))
        count += d.size
    return total / count if count else 0.0


def _pack_ints(u: NDArray[np.uint64]) -> tuple[int, int, list[int], bytes | memoryview]:
    """(order, planes, heads, shuffled bytes) of a uint64 column."""
    n = u.shape[0]
    orders = [o for o in (0, 1, 2) if o < max(n, 1)]
    costs = [_diff_cost(u, o) for o in orders]
    order = orders[int(np.argmin(costs))]
    heads: list[int] = []
    d = u
    for _ in range(order):
        heads.append(int(d[0]))
        d = d[1:] - d[:-1]
    z = _zigzag(np.ascontiguousarray(d)).astype(_U64, copy=False)
    top = int(z.max()) if z.size else 0
    planes = (top.bit_length() + 7) // 8
    data = np.empty((planes, z.size), dtype=np.uint8)
    data[...] = z.view(np.uint8).reshape(-1, 8)[:, :planes].T
    return order, planes, heads, data.reshape(-1).data


def _unpack_ints(raw: bytes, n: int, order: int, planes: int, heads: list[int]) -> Any:
    m = n - order
    if len(raw) != m * planes:
        raise ValueError("corrupt blob: column payload size mismatch")
    out8 = np.zeros((m, 8), dtype=np.uint8)
    if planes:
        out8[:, :planes] = np.frombuffer(raw, dtype=np.uint8).reshape(planes, m).T
    d = _unzigzag(out8.view(_U64).reshape(m).astype(np.uint64))
    for level in range(order - 1, -1, -1):
        h = np.uint64(heads[level])
        d = np.concatenate([[h], h + np.cumsum(d, dtype=np.uint64)]).astype(np.uint64)
    return d


# --------------------------------------------------------------------------------------------
# float columns


def _decimal_digits(v: NDArray[np.float64]) -> tuple[int, NDArray[np.int64]] | None:
    """Smallest k <= 9 with v == float(m) / 10**k bit for bit for integers m, and m."""
    if v.size == 0:
        return None
    vmax = max(float(np.max(v)), -float(np.min(v)))  # NaN or inf: not finite, no decimals
    if not np.isfinite(vmax):
        return None
    probe = v[:: max(1, v.size // 512)][:512]
    with np.errstate(all="ignore"):
        for k in range(_MAX_DECIMALS + 1):
            scale = 10.0**k
            if vmax * scale >= 2.0**62:
                return None
            pm = np.rint(probe * scale)
            if not np.array_equal((pm / scale).view(np.uint64), probe.view(np.uint64)):
                continue
            f = np.multiply(v, scale)
            np.rint(f, out=f)
            m = f.astype(np.int64)
            np.divide(m, scale, out=f)  # back to float64, in the same buffer
            if np.array_equal(f.view(np.uint64), v.view(np.uint64)):
                return k, m
    return None


def _encode_float(
    v: NDArray[np.float64],
) -> tuple[int, int, int, int, list[int], bytes | memoryview]:
    dec = _decimal_digits(v)
    if dec is not None:
        k, m = dec
        order, planes, heads, data = _pack_ints(m.view(np.uint64))
        return _DECIMAL, k, order, planes, heads, data
    order, planes, heads, data = _pack_ints(v.view(np.uint64))
    return _BITS, 0, order, planes, heads, data


def _decode_float(
    codec: int, k: int, raw: bytes, n: int, order: int, planes: int, heads: list[int]
) -> NDArray[np.float64]:
    u = _unpack_ints(raw, n, order, planes, heads)
    if codec == _DECIMAL:
        return np.asarray(u.view(np.int64).astype(np.float64) / 10.0**k, dtype=np.float64)
    return np.asarray(u.view(np.float64), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# mode and mtq


def _encode_mode(mode: NDArray[np.str_], runs: Runs | None = None) -> tuple[int, bytes]:
    labels, codes, lengths = mode_runs(mode) if runs is None else runs
    parts = [struct.pack("<I", len(labels))]
    for s in labels:
        b = s.encode("utf-8")
        parts.append(struct.pack("<I", len(b)) + b)
    parts.append(struct.pack("<Q", codes.size))
    parts.append(codes.astype("<u4").tobytes())
    parts.append(lengths.astype("<u8").tobytes())
    return int(mode.dtype.itemsize // 4), b"".join(parts)


def _decode_mode(raw: bytes, n: int, width: int) -> NDArray[np.str_]:
    pos = 0

    def take(size: int) -> bytes:
        nonlocal pos
        if pos + size > len(raw):
            raise ValueError("corrupt blob: truncated mode column")
        out = raw[pos : pos + size]
        pos += size
        return out

    (nlab,) = struct.unpack("<I", take(4))
    labels = []
    for _ in range(nlab):
        (ln,) = struct.unpack("<I", take(4))
        labels.append(take(ln).decode("utf-8"))
    (nruns,) = struct.unpack("<Q", take(8))
    codes = np.frombuffer(take(4 * nruns), dtype="<u4").astype(np.int64)
    lengths = np.frombuffer(take(8 * nruns), dtype="<u8").astype(np.int64)
    if int(lengths.sum()) != n or (codes.size and int(codes.max()) >= nlab):
        raise ValueError("corrupt blob: mode runs do not match the row count")
    lab = np.array(labels, dtype=f"<U{max(width, 1)}")
    if lab.size == 0:
        return np.empty(0, dtype=f"<U{max(width, 1)}")
    return np.repeat(lab[codes], lengths)


# --------------------------------------------------------------------------------------------
# public API


def encode_telemetry(tm: Telemetry) -> bytes:
    """Compressed columnar blob of ``tm`` (format in the module docstring)."""
    return encode_columns(len(tm), canonical_columns(tm))


def encode_columns(
    n: int,
    cols: dict[str, NDArray[Any]],
    runs: Runs | None = None,
    pool: Executor | None = None,
) -> bytes:
    """:func:`encode_telemetry` of the :func:`canonical_columns` of a pass of ``n`` rows
    (``runs``: the mode runs, made here when None). ``pool``: the columns are encoded as its
    tasks (side by side: the numpy work on whole columns and the compression release the GIL),
    else one after the other; the bytes are the same either way."""
    items = list(cols.items())
    if pool is None:
        encoded = [_encode_column(name, a, runs) for name, a in items]
    else:
        futures = [pool.submit(_encode_column, name, a, runs) for name, a in items]
        encoded = [f.result() for f in futures]
    dir_bytes = b"".join(entry for entry, _ in encoded)
    head = _HEADER.pack(MAGIC, FORMAT_VERSION, 0, len(cols), n, len(dir_bytes))
    return head + dir_bytes + b"".join(stored for _, stored in encoded)


def _encode_column(name: str, a: NDArray[Any], runs: Runs | None) -> tuple[bytes, bytes]:
    """(directory entry, zstandard frame) of one canonical column."""
    heads: list[int] = []
    codec, k, order, planes, aux = 0, 0, 0, 0, 0
    raw: bytes | memoryview
    if name == "mode":
        codec = _MODE_RLE
        aux, raw = _encode_mode(a, runs)
    elif name == "mtq":
        codec = _BOOL
        raw = np.packbits(a.astype(np.bool_)).tobytes()
    else:
        codec, k, order, planes, heads, raw = _encode_float(a.astype(np.float64, copy=False))
    # a compressor per column: a ZstdCompressor must not be shared between threads
    stored = zstandard.ZstdCompressor(level=_ZSTD_LEVEL, write_checksum=True).compress(raw)
    nm = name.encode("ascii")
    entry = (
        struct.pack("<B", len(nm))
        + nm
        + _ENTRY.pack(codec, k, order, planes, aux, len(raw), len(stored))
        + struct.pack(f"<{len(heads)}Q", *heads)
    )
    return entry, stored


def _read_directory(blob: bytes) -> tuple[int, list[dict[str, Any]], int]:
    if len(blob) < _HEADER.size:
        raise ValueError("corrupt blob: shorter than the header")
    magic, version, _flags, ncols, n, dir_len = _HEADER.unpack_from(blob, 0)
    if magic != MAGIC:
        raise ValueError("not a magbias sample blob (bad magic)")
    if version not in _VERSION_COLUMNS:
        raise ValueError(f"unsupported sample blob version {version} (this is {FORMAT_VERSION})")
    pos = _HEADER.size
    end = pos + dir_len
    if end > len(blob):
        raise ValueError("corrupt blob: truncated directory")
    entries: list[dict[str, Any]] = []
    for _ in range(ncols):
        if pos + 1 > end:
            raise ValueError("corrupt blob: truncated directory")
        ln = blob[pos]
        name = blob[pos + 1 : pos + 1 + ln].decode("ascii")
        if name not in _VERSION_COLUMNS[version] and not (
            version >= 2 and name.startswith(HK_PREFIX)
        ):
            raise ValueError(f"corrupt blob: column {name!r} in a version {version} blob")
        pos += 1 + ln
        if pos + _ENTRY.size > end:
            raise ValueError("corrupt blob: truncated directory")
        codec, k, order, planes, aux, raw_len, stored_len = _ENTRY.unpack_from(blob, pos)
        pos += _ENTRY.size
        heads = list(struct.unpack_from(f"<{order}Q", blob, pos))
        pos += 8 * order
        entries.append(
            dict(
                name=name,
                codec=codec,
                decimals=k,
                order=order,
                planes=planes,
                aux=aux,
                raw_bytes=raw_len,
                stored_bytes=stored_len,
                heads=heads,
            )
        )
    if pos != end:
        raise ValueError("corrupt blob: directory size mismatch")
    return n, entries, end


def describe_blob(blob: bytes) -> list[dict[str, Any]]:
    """The column directory of a blob (name, codec, decimals, order, planes, sizes)."""
    return _read_directory(blob)[1]


def decode_telemetry(blob: bytes) -> Telemetry:
    """Inverse of :func:`encode_telemetry`, bit for bit."""
    n, entries, pos = _read_directory(bytes(blob))
    dctx = zstandard.ZstdDecompressor()
    cols: dict[str, NDArray[Any]] = {}
    for e in entries:
        stored = blob[pos : pos + e["stored_bytes"]]
        pos += e["stored_bytes"]
        if len(stored) != e["stored_bytes"]:
            raise ValueError("corrupt blob: truncated payload")
        try:
            raw = dctx.decompress(stored, max_output_size=e["raw_bytes"])
        except zstandard.ZstdError as exc:
            raise ValueError(f"corrupt blob: column {e['name']!r}: {exc}") from None
        if len(raw) != e["raw_bytes"]:
            raise ValueError("corrupt blob: column size mismatch")
        codec = e["codec"]
        if codec in (_BITS, _DECIMAL):
            if e["order"] > max(n - 1, 0) and n:
                raise ValueError("corrupt blob: bad difference order")
            cols[e["name"]] = _decode_float(
                codec, e["decimals"], raw, n, e["order"], e["planes"], e["heads"]
            )
        elif codec == _MODE_RLE:
            cols[e["name"]] = _decode_mode(raw, n, e["aux"])
        elif codec == _BOOL:
            bits = np.unpackbits(np.frombuffer(raw, dtype=np.uint8), count=n)
            cols[e["name"]] = bits.astype(np.bool_)
        else:
            raise ValueError(f"corrupt blob: unknown codec {codec}")
    if pos != len(blob):
        raise ValueError("corrupt blob: trailing bytes")
    for required in ("time", "bx", "by", "bz", "mode"):
        if required not in cols:
            raise ValueError(f"corrupt blob: no {required!r} column")
    return _telemetry(cols, n)


def content_hash(tm: Telemetry) -> str:
    """sha256 (hex) of the canonical serialisation of the columns: a version tag and the row
    count, then per present column in ``ALL_COLUMNS`` order its name, float64 little-endian
    bytes (floats), one byte per row (``mtq``) or the mode runs (UTF-8 label, run length).
    Independent of the upload format and of the numpy string width."""
    return hash_columns(len(tm), canonical_columns(tm))


def hash_columns(n: int, cols: dict[str, NDArray[Any]], runs: Runs | None = None) -> str:
    """:func:`content_hash` of the :func:`canonical_columns` of a pass of ``n`` rows. The
    column bytes are hashed without the GIL: this can run beside :func:`encode_columns`."""
    h = hashlib.sha256()
    h.update(b"magbias.samples.v1\0" + struct.pack("<Q", n))
    for name, a in cols.items():
        h.update(name.encode("ascii") + b"\0")
        if name == "mode":
            labels, codes, lengths = mode_runs(a) if runs is None else runs
            h.update(struct.pack("<Q", codes.size))
            for c, ln in zip(codes.tolist(), lengths.tolist(), strict=True):
                b = labels[c].encode("utf-8")
                h.update(struct.pack("<I", len(b)) + b + struct.pack("<Q", ln))
        elif name == "mtq":
            h.update(np.ascontiguousarray(a, dtype=np.uint8).data)
        else:
            h.update(np.ascontiguousarray(a, dtype="<f8").data)
    return h.hexdigest()
