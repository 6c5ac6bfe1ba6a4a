"""Hostile pass bodies: deep nesting, NPZ members that are not arrays, lying ``.npy`` headers,
decompression bombs of each format, padded numbers. Each is a 4xx error naming the problem,
and a bomb is refused from its declared sizes, before it is inflated (peak memory measured
with tracemalloc, which sees numpy's and Arrow's allocations through the Python allocator
only for numpy; Arrow pools are bounded by the decoded sizes checked here)."""

from __future__ import annotations

import io
import json
import tracemalloc
import zipfile
from collections.abc import Callable
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from app.telemetry_io import PassTooLarge, PassValidationError, parse_pass

T0 = 1_773_964_800.0
NPZ = "application/x-npz"
PARQUET = "application/vnd.apache.parquet"
JSON = "application/json"
CSV = "text/csv"


def columns(n: int) -> dict[str, np.ndarray]:
    return {
        "time": T0 + np.arange(n, dtype=np.float64),
        "bx": np.full(n, 100.0),
        "by": np.full(n, -200.0),
        "bz": np.full(n, 300.0),
        "mode": np.array(["earth"] * n),
    }


def npz_of(members: dict[str, bytes | np.ndarray], compress: bool = False) -> bytes:
    """An NPZ archive; bytes members are written as given (crafted or non-array members)."""
    buf = io.BytesIO()
    how = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(buf, "w", compression=how) as zf:
        for name, value in members.items():
            if isinstance(value, bytes):
                zf.writestr(name, value)
            else:
                with zf.open(name + ".npy", "w", force_zip64=True) as fp:
                    np.lib.format.write_array(fp, value)
    return buf.getvalue()


def npy_header(shape: tuple[int, ...], descr: str = "<f8") -> bytes:
    buf = io.BytesIO()
    header = {"descr": descr, "fortran_order": False, "shape": shape}
    np.lib.format.write_array_header_1_0(buf, header)  # magic included
    return buf.getvalue()


def failure(body: bytes, ctype: str) -> PassValidationError:
    with pytest.raises(PassValidationError) as info:
        parse_pass(body, ctype)
    return info.value


def peak_bytes(fn: Callable[[], Any]) -> tuple[int, BaseException | None]:
    """Peak traced allocation (bytes) while ``fn`` runs, and what it raised."""
    tracemalloc.start()
    try:
        fn()
        raised = None
    except Exception as e:  # the caller checks the type
        raised = e
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return peak, raised


# ------------------------------------------------------------------------------------------
# JSON


@pytest.mark.parametrize("prefix", [b'{"time": ', b'{"time": [1], "bx": '])
def test_deeply_nested_json_is_a_validation_error(prefix: bytes) -> None:
    body = prefix + b"[" * 100_000
    with pytest.raises(PassValidationError, match="nested too deeply"):
        parse_pass(body, JSON)


def test_json_top_level_nesting_is_a_validation_error() -> None:
    with pytest.raises(PassValidationError, match="one object of columns"):
        parse_pass(b"[" * 100_000, JSON)


def test_json_column_beyond_the_row_limit_is_413_before_it_is_built() -> None:
    n = 2_000_000
    body = b'{"time": [' + b",".join([b"0"] * n) + b'], "bx": []}'
    peak, raised = peak_bytes(lambda: parse_pass(body, JSON, max_samples=1000))
    assert isinstance(raised, PassTooLarge) and "1000" in str(raised)
    # the decoded text (one byte a character) is held; a list of 2e6 values (16 MB) is not
    assert peak < len(body) + (2 << 20), (peak, len(body))


def test_json_syntax_after_the_columns_is_reported_like_the_decoder() -> None:
    good = {k: v.tolist() for k, v in columns(3).items()}
    text = json.dumps(good)
    for body, msg in (
        (text[:-1] + ', "bx" [1]}', "Expecting ':' delimiter"),
        (text + " x", "Extra data"),
        (text[:-1] + " 3}", "Expecting ',' delimiter"),
        ('{"time": [1],}', "Expecting property name"),
    ):
        with pytest.raises(PassValidationError, match=msg):
            parse_pass(body.encode(), JSON)
    dup = (text[:-1] + ', "bx": [1]}').encode()
    e = failure(dup, JSON)
    assert e.column == "bx" and "duplicate" in str(e)
    assert len(parse_pass(("\n " + text + "\n").encode(), JSON)) == 3
    assert len(parse_pass(text.encode("utf-16"), JSON)) == 3


# ------------------------------------------------------------------------------------------
# NPZ


def test_npz_member_that_is_not_an_array_is_named() -> None:
    cols = columns(4)
    for name, value in (("bx", b"\x00" * 32), ("notes.txt", b"hello")):
        members: dict[str, bytes | np.ndarray] = dict(cols)
        if name == "bx":
            del members["bx"]
        members[name] = value
        e = failure(npz_of(members), NPZ)
        assert e.column == name and "not a .npy array" in str(e), str(e)


def test_npz_member_with_a_broken_npy_header_is_named() -> None:
    members: dict[str, bytes | np.ndarray] = dict(columns(4))
    del members["by"]
    members["by.npy"] = b"\x93NUMPY\x01\x00\xff\xffgarbage"
    e = failure(npz_of(members), NPZ)
    assert e.column == "by" and "by.npy" in str(e)


def test_npy_header_declaring_a_huge_shape_is_refused_without_allocating() -> None:
    huge = npy_header((2**40,)) + b"\x00" * 64
    members: dict[str, bytes | np.ndarray] = dict(columns(4))
    del members["bx"]
    members["bx.npy"] = huge
    peak, raised = peak_bytes(lambda: parse_pass(npz_of(members), NPZ))
    assert isinstance(raised, PassValidationError) and raised.column == "bx", raised
    assert peak < 4 << 20
    # every member declaring 2**40 rows: the row limit, from the headers alone
    crafted = {k + ".npy": npy_header((2**40,)) + b"\x00" * 64 for k in ("time", "bx", "by", "bz")}
    crafted["mode.npy"] = npy_header((2**40,), "<U5")
    peak, raised = peak_bytes(lambda: parse_pass(npz_of(crafted), NPZ))  # type: ignore[arg-type]
    assert isinstance(raised, PassTooLarge) and str(2**40) in str(raised), raised
    assert peak < 4 << 20


def test_npy_header_declaring_more_data_than_the_member_holds_is_422() -> None:
    members: dict[str, bytes | np.ndarray] = dict(columns(4))
    del members["bz"]
    members["bz.npy"] = npy_header((4,)) + b"\x00" * 8  # 4 values declared, 1 held
    e = failure(npz_of(members), NPZ)
    assert e.column == "bz" and "declares 4 values" in str(e)


def test_npz_zip_bomb_is_refused_from_the_central_directory() -> None:
    n = 8_000_000  # 64 MB of zeros per column, about 60 kB deflated
    cols: dict[str, bytes | np.ndarray] = {
        "time": np.zeros(n),
        "bx": np.zeros(n),
        "by": np.zeros(n),
        "bz": np.zeros(n),
        "mode": np.full(n, "e"),
    }
    body = npz_of(cols, compress=True)
    del cols
    assert len(body) < 1 << 20
    # beyond the decode limit: refused before any member is opened
    peak, raised = peak_bytes(lambda: parse_pass(body, NPZ, max_decoded_bytes=64 << 20))
    assert isinstance(raised, PassTooLarge) and "decompressed" in str(raised), raised
    assert peak < 4 << 20
    # within it but beyond the row limit: refused from the .npy headers
    peak, raised = peak_bytes(lambda: parse_pass(body, NPZ, max_samples=1000))
    assert isinstance(raised, PassTooLarge) and "8000000" in str(raised), raised
    assert peak < 4 << 20


# ------------------------------------------------------------------------------------------
# Parquet


def parquet_of(table: pa.Table) -> bytes:
    out = io.BytesIO()
    pq.write_table(table, out)
    return out.getvalue()


def test_parquet_highly_compressible_columns_are_refused_from_the_footer() -> None:
    n = 2_000_000  # constant columns: a few kB of pages, 16 MB each once decoded
    table = pa.table(
        {
            "time": pa.array(np.zeros(n)),
            "bx": pa.array(np.zeros(n)),
            "by": pa.array(np.zeros(n)),
            "bz": pa.array(np.zeros(n)),
            "mode": pa.array(["earth"] * n).dictionary_encode(),
        }
    )
    body = parquet_of(table)
    del table
    assert len(body) < 1 << 20
    peak, raised = peak_bytes(lambda: parse_pass(body, PARQUET, max_decoded_bytes=32 << 20))
    assert isinstance(raised, PassTooLarge) and "decompressed" in str(raised), raised
    assert peak < 4 << 20
    with pytest.raises(PassTooLarge, match="2000000 samples"):
        parse_pass(body, PARQUET, max_samples=1000)


def test_parquet_string_dictionary_bomb_is_refused_before_expansion() -> None:
    n = 2_000
    label = "2026-03-20T00:00:00" + "0" * 20_000 + "Z"  # 40 MB once expanded
    table = pa.table(
        {
            "time": pa.array([label] * n).dictionary_encode(),
            "bx": pa.array(np.zeros(n)),
            "by": pa.array(np.zeros(n)),
            "bz": pa.array(np.zeros(n)),
            "mode": pa.array(["earth"] * n),
        }
    )
    body = parquet_of(table)
    assert len(body) < 1 << 20
    with pytest.raises(PassTooLarge, match="decoded"):
        parse_pass(body, PARQUET, max_decoded_bytes=8 << 20)


def test_parquet_string_times_still_parse() -> None:
    cols = columns(5)
    iso = [f"2026-03-20T00:00:0{i}Z" for i in range(5)]
    table = pa.table({**{k: pa.array(v) for k, v in cols.items() if k != "time"}, "time": iso})
    tm = parse_pass(parquet_of(table), PARQUET)
    assert tm.time_unix.tolist() == (T0 + np.arange(5)).tolist()


# ------------------------------------------------------------------------------------------
# CSV: numbers with surrounding spaces (README "Numbers": not allowed)


@pytest.mark.parametrize(
    ("cell", "column"), [(" 1.5", "bx"), ("1.5 ", "by"), ("\t1.5", "bz"), (" 1", "mtq")]
)
def test_csv_number_with_surrounding_whitespace_is_422(cell: str, column: str) -> None:
    rows = {"bx": "1.5", "by": "2.5", "bz": "3.5", "mtq": "0"}
    rows[column] = cell
    line2 = f"{T0 + 1},{rows['bx']},{rows['by']},{rows['bz']},earth,{rows['mtq']}"
    body = f"time,bx,by,bz,mode,mtq\n{T0},1,2,3,earth,0\n{line2}\n".encode()
    e = failure(body, CSV)
    assert (e.row, e.line, e.column) == (2, 3, column)
    assert "whitespace" in str(e)


def test_csv_spaces_inside_labels_and_times_are_kept() -> None:
    body = (
        b'time,bx,by,bz,mode\n2026-03-20 00:00:00Z,1,2,3,"safe, hold"\n'
        b"2026-03-20 00:00:01Z,1,2,3,fine pointing\n"
    )
    tm = parse_pass(body, CSV)
    assert tm.mode.tolist() == ["safe, hold", "fine pointing"]
    assert tm.time_unix.tolist() == [T0, T0 + 1]


def test_json_columns_refused_by_the_decoder_are_not_kept_alive_by_their_errors() -> None:
    """Each array the standard decoder reads is converted and dropped before the next: a cell
    error found in it (kept to be reported in row-major order) keeps no reference to it."""
    n = 200_000
    zeros = "[true," + ",".join(["0.0"] * (n - 1)) + "]"  # `true`: the standard decoder
    body = ("{" + ",".join(f'"{k}":{zeros}' for k in ("time", "bx", "by", "bz")) + "}").encode()
    one_list = n * (8 + 24)  # a list of n float objects
    peak, raised = peak_bytes(lambda: parse_pass(body, JSON))
    assert isinstance(raised, PassValidationError) and "'mode'" in str(raised)
    # the decoded text and about one column's list and array at a time, not four lists
    assert peak < len(body) + 2 * one_list, (peak, len(body), one_list)
