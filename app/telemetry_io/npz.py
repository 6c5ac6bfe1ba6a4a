"""NPZ passes: a ``numpy.savez`` archive holding one 1-D ``NAME.npy`` array per column.

Read without trusting the archive: every member must be a ``.npy`` array (named in the error
otherwise); the members' decompressed sizes (zip central directory) must not exceed the decode
limit, and each ``.npy`` header (shape, dtype) is read and checked, against the row limit and
against the bytes its member holds, before any array is allocated or decompressed.
"""

from __future__ import annotations

import io
import struct
import zipfile
import zlib
from typing import IO, Any

import numpy as np
import pyarrow as pa
from numpy.lib import format as npy_format
from numpy.typing import NDArray

from calib_core import Telemetry

from .checks import Mode, Options, check_columns, check_count, check_lengths
from .columns import ColumnSource, convert_columns
from .errors import CellError, PassTooLarge, PassValidationError
from .times import ns_to_unix, parse_time_strings

_NPY_MAGIC = b"\x93NUMPY"
#: A zip local file header (signature ... file name length, extra field length).
_LOCAL_HEADER = struct.Struct("<4s5H3L2H")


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
            raise CellError(int(np.argmax(nat)), "time", "empty cell (NaT)")
        return ns_to_unix(a)
    if a.dtype.kind in "US":
        arr = pa.array(a if a.dtype.kind == "U" else a.astype(str), pa.string())
        return parse_time_strings(arr)[0]
    raise PassValidationError(
        f"column 'time' has dtype {a.dtype}; use float Unix seconds, datetime64 or ISO strings",
        column="time",
    )


class _Arrays(ColumnSource):
    def __init__(self, arrays: dict[str, NDArray[Any]]) -> None:
        self.arrays = arrays

    def time(self) -> NDArray[np.float64]:
        return _numpy_time(self.arrays.pop("time"))

    def mode(self) -> Mode:
        a = self.arrays["mode"]
        if a.dtype.kind not in "US":
            raise PassValidationError(
                f"column 'mode' has dtype {a.dtype}; strings are required", column="mode"
            )
        return Mode.from_arrow(pa.array(a if a.dtype.kind == "U" else a.astype(str), pa.string()))

    def number(self, name: str) -> NDArray[np.float64]:
        return _numpy_column(name, self.arrays.pop(name))


def _open(body: bytes) -> zipfile.ZipFile:
    if body.startswith(_NPY_MAGIC):
        raise PassValidationError("not an NPZ archive (a single .npy array was given)")
    try:
        return zipfile.ZipFile(io.BytesIO(body))
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as e:
        raise PassValidationError(f"not a valid NPZ file: {e}") from None


def _header(fp: IO[bytes], member: str) -> tuple[tuple[int, ...], np.dtype[Any], int]:
    """(shape, dtype, header bytes) of a ``.npy`` stream, read without its data."""
    try:
        version = npy_format.read_magic(fp)
        if version == (1, 0):
            shape, _, dtype = npy_format.read_array_header_1_0(fp)
        elif version in ((2, 0), (3, 0)):
            shape, _, dtype = npy_format.read_array_header_2_0(fp)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        raise PassValidationError(
            f"NPZ member {member!r} is not a .npy array: {e}", column=member[:-4]
        ) from None
    return tuple(shape), dtype, fp.tell()


def _declared(zf: zipfile.ZipFile, opts: Options) -> dict[str, zipfile.ZipInfo]:
    """The members by column name, after the name, structure and decoded-size checks."""
    infos = zf.infolist()
    for info in infos:
        if not info.filename.endswith(".npy"):
            raise PassValidationError(
                f"NPZ member {info.filename!r} is not a .npy array (an NPZ pass holds one "
                "NAME.npy array per column)",
                column=info.filename,
            )
    names = [info.filename[:-4] for info in infos]
    check_columns(names, line=None)
    total = sum(info.file_size for info in infos)
    if total > opts.max_decoded_bytes:
        raise PassTooLarge(total, opts.max_decoded_bytes, unit="bytes once decompressed")
    opts.decoded(total)
    return dict(zip(names, infos, strict=True))


def _stored_data(body: bytes, info: zipfile.ZipInfo) -> int | None:
    """Offset in ``body`` of the bytes of a member stored uncompressed (and not encrypted),
    after its CRC-32 is checked as zipfile would; None for any other member."""
    if info.compress_type != zipfile.ZIP_STORED or info.flag_bits & 0x1:
        return None
    at = info.header_offset
    local = bytes(memoryview(body)[at : at + _LOCAL_HEADER.size])
    if len(local) < _LOCAL_HEADER.size:
        return None
    magic, *_, name_len, extra_len = _LOCAL_HEADER.unpack(local)
    start: int = at + _LOCAL_HEADER.size + name_len + extra_len
    if magic != b"PK\x03\x04" or start + info.file_size > len(body):
        return None
    if zlib.crc32(memoryview(body)[start : start + info.file_size]) != info.CRC:
        raise PassValidationError(
            f"cannot read array: Bad CRC-32 for file {info.filename!r}", column=info.filename[:-4]
        )
    return start


def _read_member(
    body: bytes, zf: zipfile.ZipFile, name: str, info: zipfile.ZipInfo, n: int
) -> NDArray[Any]:
    with zf.open(info) as fp:
        _, dtype, start = _header(fp, info.filename)
        if info.file_size < start + n * dtype.itemsize:
            raise PassValidationError(
                f"NPZ member {info.filename!r} declares {n} values of {dtype} but holds "
                f"{info.file_size - start} bytes of data",
                column=name,
            )
    at = _stored_data(body, info)
    if at is not None:  # an uncompressed member (numpy.savez): its bytes in the body, no copy
        return np.frombuffer(body, dtype=dtype, count=n, offset=at + start)
    with zf.open(info) as fp:
        try:
            return np.asarray(npy_format.read_array(fp, allow_pickle=False))
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
            raise PassValidationError(f"cannot read array: {e}", column=name) from None


def _shapes(zf: zipfile.ZipFile, members: dict[str, zipfile.ZipInfo]) -> dict[str, int]:
    """The length of every member from its header (1-D, not an object array)."""
    lengths: dict[str, int] = {}
    for name, info in members.items():
        with zf.open(info) as fp:
            shape, dtype, _ = _header(fp, info.filename)
        if dtype.hasobject:
            raise PassValidationError(
                "cannot read array: object arrays are not allowed", column=name
            )
        if len(shape) != 1:
            raise PassValidationError(
                f"column {name!r} must be a 1-D array, got shape {shape}", column=name
            )
        lengths[name] = int(shape[0])
    return lengths


def parse_npz(body: bytes, opts: Options) -> Telemetry:
    """An NPZ pass (package docstring for the rules)."""
    with _open(body) as zf:  # read in place: io.BytesIO of bytes shares them
        members = _declared(zf, opts)
        n = check_lengths(_shapes(zf, members))
        check_count(n, opts)
        arrays = {name: _read_member(body, zf, name, info, n) for name, info in members.items()}
    return convert_columns(list(members), _Arrays(arrays), opts, n)
