"""The lean paths of the pass readers give what the general paths give: NPZ members stored
uncompressed read in place (CRC still checked), Parquet ISO times read per block without a
dictionary (first null, else first empty cell, else first bad time of the whole column), JSON
integer ``-0`` on the byte reader, and the (n, 3) field array filled in place."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from app.telemetry_io import PassValidationError, parse_pass
from app.telemetry_io.checks import stack_for, stacked
from app.telemetry_io.times import BLOCK_ROWS

T0 = 1_773_964_800.0
NPZ = "application/x-npz"
PARQUET = "application/vnd.apache.parquet"
ISO_T0 = "2026-03-20T00:00:00"


def _columns(n: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(7)
    return {
        "time": T0 + 0.1 * np.arange(n),
        "bx": np.round(rng.normal(0, 10_000, n).clip(-30_000, 30_000), 3),
        "by": np.round(rng.normal(0, 10_000, n).clip(-30_000, 30_000), 3),
        "bz": np.round(rng.normal(0, 10_000, n).clip(-30_000, 30_000), 3),
        "mode": np.where(np.arange(n) % 3 == 0, "earth", "sun"),
    }


def test_npz_stored_members_read_in_place_equal_deflated_ones() -> None:
    cols = _columns(10_000)
    stored, deflated = io.BytesIO(), io.BytesIO()
    np.savez(stored, **cols)  # type: ignore[arg-type]
    np.savez_compressed(deflated, **cols)  # type: ignore[arg-type]
    a = parse_pass(stored.getvalue(), NPZ)
    b = parse_pass(deflated.getvalue(), NPZ)
    assert a.equals(b)
    assert np.array_equal(a.b_nT, np.column_stack([cols["bx"], cols["by"], cols["bz"]]))
    assert a.mode.tolist() == cols["mode"].tolist()


def test_npz_stored_member_with_a_corrupted_byte_is_422_naming_it() -> None:
    buf = io.BytesIO()
    np.savez(buf, **_columns(1_000))  # type: ignore[arg-type]
    body = bytearray(buf.getvalue())
    with zipfile.ZipFile(io.BytesIO(bytes(body))) as zf:
        info = zf.getinfo("by.npy")
    # a byte of by's data (after the 30-byte local header, the name and the .npy header)
    body[info.header_offset + 30 + len("by.npy") + 200] ^= 0xFF
    with pytest.raises(PassValidationError) as e:
        parse_pass(bytes(body), NPZ)
    assert e.value.column == "by" and "CRC" in str(e.value)


def _iso(n: int) -> list[str | None]:
    t = np.datetime64(ISO_T0, "ms") + np.arange(n) * np.timedelta64(100, "ms")
    return [f"{s}Z" for s in t.astype(str)]


def _parquet_times(times: list[str | None], dictionary: bool = False) -> bytes:
    n = len(times)
    arr = pa.array(times, pa.string())
    table = pa.table(
        {
            "time": arr.dictionary_encode() if dictionary else arr,
            "bx": np.zeros(n),
            "by": np.ones(n),
            "bz": np.zeros(n),
            "mode": ["earth"] * n,
        }
    )
    out = io.BytesIO()
    pq.write_table(table, out, row_group_size=n // 2 + 1)
    return out.getvalue()


@pytest.mark.parametrize("dictionary", [False, True])
def test_parquet_iso_times_per_block_match_the_exact_parse(dictionary: bool) -> None:
    n = 3 * BLOCK_ROWS + 17  # several blocks and two row groups
    tm = parse_pass(_parquet_times(_iso(n), dictionary), PARQUET)
    expected = T0 + np.arange(n) * 0.1  # ISO ms times: the nearest double of each instant
    assert np.max(np.abs(tm.time_unix - expected)) < 1e-6
    ref = np.array([T0 + i / 10 for i in range(n)])  # exact decimal instants, rounded once
    assert np.array_equal(tm.time_unix[:1000], np.round(ref[:1000], 1))


@pytest.mark.parametrize(
    ("edits", "row", "message"),
    [
        ({5: "bad", 2 * BLOCK_ROWS + 3: None}, 2 * BLOCK_ROWS + 4, "empty cell (null)"),
        ({5: "bad", 2 * BLOCK_ROWS + 3: ""}, 2 * BLOCK_ROWS + 4, "empty cell"),
        ({BLOCK_ROWS + 9: "2026-13-01T00:00:00Z"}, BLOCK_ROWS + 10, "month out of range"),
    ],
)
def test_parquet_time_errors_name_the_row_of_the_whole_column(
    edits: dict[int, str | None], row: int, message: str
) -> None:
    times = _iso(3 * BLOCK_ROWS)
    for i, v in edits.items():
        times[i] = v
    with pytest.raises(PassValidationError) as e:
        parse_pass(_parquet_times(times), PARQUET)
    assert e.value.row == row and e.value.column == "time", e.value
    assert str(e.value).endswith(message), e.value


def test_json_integer_minus_zero_is_plus_zero_as_for_the_decoder() -> None:
    n = 5
    doc = (
        '{"time":[' + ",".join(str(T0 + i) for i in range(n)) + "],"
        '"bx":[-0,-0.0,1,-0e1,-0],"by":[0,0,0,0,0],"bz":[1,2,3,4,5],'
        '"mode":["e","e","e","e","e"]}'
    )
    tm = parse_pass(doc.encode(), "application/json")
    ref = np.array(json.loads(doc)["bx"], dtype=np.float64)
    assert np.array_equal(np.signbit(tm.b_nT[:, 0]), np.signbit(ref))
    assert np.signbit(tm.b_nT[:, 0]).tolist() == [False, True, False, True, False]


def test_group_columns_filled_in_place_are_stacked_without_a_copy() -> None:
    stacks: dict[tuple[str, ...], np.ndarray] = {}
    cols = {}
    for j, name in enumerate(("bx", "by", "bz")):
        dest = stack_for(name, 4, stacks)
        dest[:] = np.arange(4) + 10 * j
        cols[name] = dest
    b = stacked(cols, ("bx", "by", "bz"))
    assert b is stacks[("bx", "by", "bz")]
    assert b.tolist() == [[0, 10, 20], [1, 11, 21], [2, 12, 22], [3, 13, 23]]
    # columns in another order, or separate arrays: a copy in the order asked
    swapped = stacked({"bx": cols["by"], "by": cols["bx"], "bz": cols["bz"]}, ("bx", "by", "bz"))
    assert swapped is not b and swapped[:, 0].tolist() == [10, 11, 12, 13]
    assert stack_for("temperature", 4, stacks) is None


@pytest.mark.parametrize("repeat", range(3))
def test_parquet_columns_read_side_by_side_report_the_row_major_first_problem(
    repeat: int,
) -> None:
    """The Parquet columns are converted two at a time: the problem reported is still the
    first in row order (then column order), whichever thread finished first."""
    n = 5000
    cols = _columns(n)
    table = {k: pa.array(v) for k, v in cols.items()}
    by = cols["by"].copy()
    by[4000] = np.nan  # row 4001
    times = [f"2026-03-20T00:00:{i * 0.01:06.3f}Z" for i in range(n)]
    bad = 2500 + repeat
    times[bad] = "not a time"  # the earliest problem, in the slowest column
    table.update(by=pa.array(by), time=pa.array(times))
    body = io.BytesIO()
    pq.write_table(pa.table(table), body)
    with pytest.raises(PassValidationError) as err:
        parse_pass(body.getvalue(), "application/vnd.apache.parquet")
    assert (err.value.row, err.value.column) == (bad + 1, "time")
    bx = pa.array([None if i == 10 + repeat else v for i, v in enumerate(cols["bx"])])
    table.update(bx=bx)  # now an earlier problem in a fast column
    body = io.BytesIO()
    pq.write_table(pa.table(table), body)
    with pytest.raises(PassValidationError) as err:
        parse_pass(body.getvalue(), "application/vnd.apache.parquet")
    assert (err.value.row, err.value.column) == (11 + repeat, "bx")
