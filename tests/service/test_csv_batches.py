"""The CSV fast path reads the body one Arrow batch at a time into the final arrays.

With a small block size a pass spans many batches: the result must equal the one-batch parse
and the written pass bit for bit, problems in a later batch (or across a batch boundary) must
name the same row, line and column as the precise pass (Python ``csv``) over the whole body,
and the Arrow memory held at any time must stay a few batches, not the whole body.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pyarrow as pa
import pytest

from app.telemetry_io import PassTooLarge, PassValidationError, checks, parse_pass, write_pass_csv
from app.telemetry_io import csv as tio_csv
from app.telemetry_io.checks import Options
from calib_core import Telemetry
from tests.helpers.factories import random_attitude_and_field

CSV = "text/csv"
T0 = 1_773_964_800.0  # 2026-03-20T00:00:00Z
BLOCK = 4096  # bytes of body per Arrow batch in these tests (about 90 rows)
CHECK = 128  # rows per block of the value checks in these tests


@pytest.fixture
def small_batches(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Batches of :data:`BLOCK` bytes in slices of three, value checks per :data:`CHECK` rows;
    returns the row counts of the batches converted."""
    seen: list[int] = []
    add = tio_csv._FastColumns.add

    def counting_add(self: Any, batch: pa.RecordBatch, unix: Any = None) -> None:
        seen.append(batch.num_rows)
        add(self, batch, unix)

    monkeypatch.setattr(tio_csv, "_CSV_BLOCK_BYTES", BLOCK)
    monkeypatch.setattr(tio_csv, "_CSV_SLICE_BYTES", 3 * BLOCK)  # slices parsed at once
    monkeypatch.setattr(checks, "CHECK_ROWS", CHECK)
    monkeypatch.setattr(tio_csv._FastColumns, "add", counting_add)
    return seen


def _no_slow_path(monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*args: object) -> None:
        raise AssertionError("the slow path was used for a valid pass")

    monkeypatch.setattr(tio_csv, "_parse_csv_slow", fail)


def _telemetry(n: int, labels: list[str] | None = None) -> Telemetry:
    rng = np.random.default_rng(11)
    q, b = random_attitude_and_field(rng, n)
    labels = labels or ["earth", "sun", "safe, hold", 'q"uote', "Ωmega"]
    return Telemetry(
        time_unix=T0 + 0.1 * np.arange(n),
        b_nT=b,
        mode=np.array([labels[(i // 97) % len(labels)] for i in range(n)]),
        quat_wxyz=q,
        mtq=rng.random(n) < 0.3,
        temperature_C=rng.normal(20, 5, n).round(2),
    )


def _rows(n: int) -> list[str]:
    return [f"{T0 + 0.1 * i:.1f},{i % 97}.5,-{i % 89}.25,{i % 83}.125,earth,0" for i in range(n)]


def _body(rows: list[str]) -> bytes:
    return ("time,bx,by,bz,mode,mtq\n" + "\n".join(rows) + "\n").encode()


@pytest.mark.parametrize("time_format", ["iso", "unix"])
def test_many_batches_equal_the_written_pass(
    small_batches: list[int], monkeypatch: pytest.MonkeyPatch, time_format: str
) -> None:
    tm = _telemetry(5000)
    body = write_pass_csv(tm, time_format=time_format)  # type: ignore[arg-type]
    _no_slow_path(monkeypatch)
    got = parse_pass(body, CSV)
    assert len(small_batches) > 20 and sum(small_batches) == 5000
    assert got.equals(tm)
    # the mode labels first appear in different batches: one dictionary in the end
    assert got.mode.tolist() == tm.mode.tolist()


def test_mode_labels_beyond_256_across_batches(
    small_batches: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    labels = [f"m{k:03d}" for k in range(300)]
    tm = _telemetry(300 * 97, labels)  # a new label every 97 rows, 300 in all
    _no_slow_path(monkeypatch)
    got = parse_pass(write_pass_csv(tm), CSV)
    assert len(small_batches) > 100
    assert got.mode.tolist() == tm.mode.tolist()


def test_blank_lines_leave_capacity_unused(
    small_batches: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = _rows(1000)
    body = ("time,bx,by,bz,mode,mtq\n" + "\n\n".join(rows) + "\n\r\n").encode()
    _no_slow_path(monkeypatch)
    got = parse_pass(body, CSV)
    ref = parse_pass(_body(rows), CSV)
    assert len(small_batches) > 5
    assert got.equals(ref) and len(got) == 1000
    assert got.b_nT.flags.c_contiguous and got.b_nT.base is None


def _bad(rows: list[str], i: int, cell: int, text: str) -> None:
    fields = rows[i].split(",")
    fields[cell] = text
    rows[i] = ",".join(fields)


# (row index 0-based, field index, text, column, message part): each in a late batch
_PROBLEMS = [
    (3001, 1, "", "bx", "empty cell"),
    (2950, 2, "1.2.3", "by", "is not a number"),
    (2777, 0, "2026-03-20T00:00:00Z", "time", "mixed formats"),
    (3100, 4, "", "mode", "empty mode label"),
    (3333, 3, "2e5", "bx,by,bz", "exceeds the sensor range"),
    (2999, 5, "2", "mtq", "mtq must be 0 or 1"),
    (3500, 1, "nan", "bx", "NaN is not allowed"),
]


@pytest.mark.parametrize(("i", "cell", "text", "column", "message"), _PROBLEMS)
def test_a_problem_in_a_later_batch_names_its_row(
    small_batches: list[int], i: int, cell: int, text: str, column: str, message: str
) -> None:
    rows = _rows(4000)
    _bad(rows, i, cell, text)
    body = _body(rows)
    with pytest.raises(PassValidationError) as info:
        parse_pass(body, CSV)
    e = info.value
    assert (e.row, e.line, e.column) == (i + 1, i + 2, column), str(e)
    assert message in str(e)
    assert len(small_batches) > 1  # the fast path read several batches first
    with pytest.raises(PassValidationError) as slow:
        tio_csv._parse_csv_slow(body, tio_csv._csv_header(body), Options(1e5, 1e-3, 10**7))
    assert str(slow.value) == str(e)


def test_times_not_increasing_across_a_batch_boundary(small_batches: list[int]) -> None:
    rows = _rows(4000)
    tm = parse_pass(_body(rows), CSV)
    assert len(small_batches) > 10
    boundary = int(np.cumsum(small_batches)[5])  # the first row of the 7th batch
    _bad(rows, boundary, 0, f"{T0 + 0.1 * (boundary - 1):.1f}")
    with pytest.raises(PassValidationError) as info:
        parse_pass(_body(rows), CSV)
    e = info.value
    assert (e.row, e.line, e.column) == (boundary + 1, boundary + 2, "time")
    assert "duplicates the previous row's" in str(e)
    assert len(tm) == 4000


@pytest.mark.parametrize("k", [1, 7, 20])
def test_problems_at_a_check_block_boundary(small_batches: list[int], k: int) -> None:
    """The first row of a block of the value checks, compared with the last of the block
    before (times), and each rule's first failing row found in a later block."""
    j = k * CHECK - 1
    norm = math.sqrt((j % 97 + 0.5) ** 2 + (j % 89 + 0.25) ** 2 + 2e5**2)  # the row's |B|
    for i, cell, text, column, message in [
        (k * CHECK, 0, f"{T0 + 0.1 * (k * CHECK - 1):.1f}", "time", "duplicates"),
        (k * CHECK, 0, f"{T0 + 0.1 * (k * CHECK - 2):.1f}", "time", "is earlier than"),
        (j, 3, "2e5", "bx,by,bz", f"|B| = {norm:.3f} nT exceeds"),
        (k * CHECK, 5, "-1", "mtq", "got -1"),
        (k * CHECK + 1, 2, "inf", "by", "infinite value"),
    ]:
        rows = _rows(3000)
        _bad(rows, i, cell, text)
        with pytest.raises(PassValidationError) as info:
            parse_pass(_body(rows), CSV)
        e = info.value
        assert (e.row, e.line, e.column) == (i + 1, i + 2, column), str(e)
        assert message in str(e), str(e)


def test_row_limit_is_exact_and_comes_before_cells_of_an_early_batch(
    small_batches: list[int],
) -> None:
    rows = _rows(3000)
    _bad(rows, 10, 1, "")  # an empty cell in the first batch
    with pytest.raises(PassTooLarge, match="pass has 3000 samples, more than the limit of 2000"):
        parse_pass(_body(rows), CSV, max_samples=2000)
    rows = _rows(3000)
    with pytest.raises(PassTooLarge, match="pass has 3000 samples, more than the limit of 2999"):
        parse_pass(_body(rows), CSV, max_samples=2999)
    assert len(parse_pass(_body(rows), CSV, max_samples=3000)) == 3000


def test_a_lone_carriage_return_ends_a_record_as_in_the_slow_pass(
    small_batches: list[int],
) -> None:
    rows = _rows(2000)
    # the second half ends its records with lone carriage returns: more records than newlines
    body = _body(rows[:1000]) + ("\r".join(rows[1000:]) + "\n").encode()
    got = parse_pass(body, CSV)
    assert got.equals(parse_pass(_body(rows), CSV))


def test_arrow_memory_held_is_a_few_batches(monkeypatch: pytest.MonkeyPatch) -> None:
    """While the pass is converted, Arrow holds a few batches, not the body's table."""
    monkeypatch.setattr(tio_csv, "_CSV_BLOCK_BYTES", 64 << 10)
    monkeypatch.setattr(tio_csv, "_CSV_SLICE_BYTES", 256 << 10)
    held: list[int] = []
    add = tio_csv._FastColumns.add

    def measuring_add(self: Any, batch: pa.RecordBatch, unix: Any = None) -> None:
        held.append(pa.total_allocated_bytes())
        add(self, batch, unix)

    monkeypatch.setattr(tio_csv._FastColumns, "add", measuring_add)
    body = _body(_rows(200_000))
    before = pa.total_allocated_bytes()
    assert len(parse_pass(body, CSV)) == 200_000
    assert len(held) > 50
    # a table of the whole body (float64 columns, time strings) would be about 2x the body
    assert max(held) - before < len(body) / 4, (max(held) - before, len(body))


def test_slow_pass_line_map_equals_one_number_a_row() -> None:
    rng = np.random.default_rng(4)
    lines = np.cumsum(1 + (rng.random(5000) < 0.05) * rng.integers(1, 4, 5000)) + 1
    m = tio_csv._Lines()
    for line in lines.tolist():
        m.append(line)
    assert len(m) == 5000 and len(m.rows) < 400  # stored where the offset changes
    assert [m[i] for i in range(5000)] == lines.tolist()


def test_slow_pass_names_lines_after_blank_lines_and_multiline_records() -> None:
    rows = _rows(300)
    rows[100] = rows[100].replace(",earth,", ',"ear\nth",')  # a record over two lines
    body = ("time,bx,by,bz,mode,mtq\n" + "\n\n".join(rows) + "\n").encode()
    body = body.replace(b"\n" + rows[250].encode(), b"\n" + rows[250][:-1].encode() + b"x")
    with pytest.raises(PassValidationError) as info:
        parse_pass(body, CSV)
    # row 251 starts on line 2 + 2 * 250 + 1 (blank lines between rows, one record of two)
    assert (info.value.row, info.value.line, info.value.column) == (251, 503, "mtq")


def test_mtq_is_read_as_flags_in_the_fast_path(
    small_batches: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    rows = _rows(2000)
    spellings = ["1.0", "-0", "0e5", "1e0", "+1", "0.000"]
    for k, text in enumerate(spellings):
        _bad(rows, 300 * k + 7, 5, text)
    with monkeypatch.context() as m:
        _no_slow_path(m)
        tm = parse_pass(_body(rows), CSV)
    assert tm.mtq is not None and tm.mtq.dtype == bool
    expected = np.zeros(2000, dtype=bool)
    expected[[300 * k + 7 for k, t in enumerate(spellings) if float(t) == 1.0]] = True
    assert np.array_equal(tm.mtq, expected)
    for text, message in [("0.5", "mtq must be 0 or 1, got 0.5"), ("nan", "NaN is not allowed")]:
        bad = list(rows)
        _bad(bad, 1500, 5, text)
        with pytest.raises(PassValidationError) as info:
            parse_pass(_body(bad), CSV)
        assert (info.value.row, info.value.column) == (1501, "mtq")
        assert message in str(info.value)


def test_the_precise_pass_starts_after_the_fast_path_let_go(
    monkeypatch: pytest.MonkeyPatch, small_batches: list[int]
) -> None:
    """A body the fast path reads to its end and then refuses (the last row a field short):
    its final arrays are freed before the precise pass allocates its own, and the precise pass
    reports the row."""
    import weakref

    made: list[weakref.ref[Any]] = []
    alive_at_slow: list[bool] = []
    init, slow = tio_csv._FastColumns.__init__, tio_csv._parse_csv_slow

    def tracked(self: Any, *a: Any) -> None:
        init(self, *a)
        made.append(weakref.ref(self))

    def checked(*a: Any) -> Any:
        alive_at_slow.extend(r() is not None for r in made)
        return slow(*a)

    monkeypatch.setattr(tio_csv._FastColumns, "__init__", tracked)
    monkeypatch.setattr(tio_csv, "_parse_csv_slow", checked)
    rows = "".join(f"{i},1.5,2,3,e,{i % 2}\n" for i in range(2000))
    body = ("time,bx,by,bz,mode,mtq\n" + rows + "2000,1,2,3,e\n").encode()
    with pytest.raises(PassValidationError) as err:
        parse_pass(body, "text/csv")
    assert err.value.row == 2001 and made and alive_at_slow == [False]
