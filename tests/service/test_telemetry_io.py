"""Pass parsing/validation (telemetry.md) and the CSV/JSON writers.

References: Python's ``datetime`` + ``fractions.Fraction`` (exact instants, correctly rounded to
float64), Python ``float()`` (nearest double) and ``format(v, '.3f')`` (correctly rounded
decimals), and the parser's own slow pass (Python ``csv``) against its Arrow fast path.
"""

from __future__ import annotations

import datetime as dt
import io
import json
import re
from fractions import Fraction
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from app.storage.codec import content_hash
from app.telemetry_io import (
    PassTooLarge,
    PassValidationError,
    UnsupportedContentType,
    iter_samples_csv,
    iter_samples_json,
    parse_pass,
    write_pass_csv,
)
from app.telemetry_io import csv as tio_csv
from app.telemetry_io.checks import Options
from calib_core import Telemetry, unix_to_iso
from tests.helpers.factories import random_attitude_and_field

T0 = 1_773_964_800.0  # 2026-03-20T00:00:00Z
CSV = "text/csv"
JSON = "application/json"


# ------------------------------------------------------------------------------------------
# references


def ref_unix(text: str) -> float:
    """Exact instant of an ISO 8601 string, correctly rounded to float64 (Fraction -> float)."""
    m = re.fullmatch(
        r"(\d{4}-\d{2}-\d{2})[Tt ](\d{2}:\d{2}:\d{2})(?:\.(\d+))?(Z|z|[+-]\d{2}(?::?\d{2})?)?",
        text,
    )
    assert m is not None
    whole = dt.datetime.fromisoformat(f"{m.group(1)}T{m.group(2)}").replace(tzinfo=dt.UTC)
    secs = Fraction(int(whole.timestamp()))
    if m.group(3):
        digits = m.group(3)
        if len(digits) > 9:  # the parser rounds to the nanosecond, half up on the 10th digit
            ns = int(digits[:9]) + (int(digits[9]) >= 5)
            secs += Fraction(ns, 10**9)
        else:
            secs += Fraction(int(digits), 10 ** len(digits))
    zone = m.group(4) or "Z"
    if zone not in ("Z", "z"):
        sign = -1 if zone[0] == "-" else 1
        hh = int(zone[1:3])
        mm = int(zone[-2:]) if len(zone) > 3 else 0
        secs -= sign * (hh * 3600 + mm * 60)
    return float(secs)


def bits(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


def csv_body(header: str, rows: list[str]) -> bytes:
    return ("\n".join([header, *rows]) + "\n").encode()


BASE_HEADER = "time,bx,by,bz,mode,qw,qx,qy,qz,x,y,z,vx,vy,vz,mtq,temperature"


def base_columns(n: int = 4) -> dict[str, list[Any]]:
    """A small valid pass with every column, as typed values (JSON) — str() gives CSV."""
    rng = np.random.default_rng(5)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return {
        "time": [unix_to_iso(T0 + 10 * i) for i in range(n)],
        "bx": [round(-12050.113 + 7 * i, 3) for i in range(n)],
        "by": [round(2240.87 - 3 * i, 3) for i in range(n)],
        "bz": [round(25001.402 + i, 3) for i in range(n)],
        "mode": ["earth"] * (n - 1) + ["sun"],
        "qw": [float(v) for v in q[:, 0]],
        "qx": [float(v) for v in q[:, 1]],
        "qy": [float(v) for v in q[:, 2]],
        "qz": [float(v) for v in q[:, 3]],
        "x": [7000.0 + i for i in range(n)],
        "y": [10.5 * i for i in range(n)],
        "z": [-3.25 * i for i in range(n)],
        "vx": [0.001 * i for i in range(n)],
        "vy": [7.5] * n,
        "vz": [-0.25] * n,
        "mtq": [0, 1] * (n // 2) + [0] * (n % 2),
        "temperature": [21.5 + 0.1 * i for i in range(n)],
    }


def cell(v: Any) -> str:
    return repr(v) if isinstance(v, float) else str(v)


def to_csv(cols: dict[str, list[Any]]) -> bytes:
    names = list(cols)
    n = len(cols[names[0]])
    rows = [",".join(cell(cols[c][i]) for c in names) for i in range(n)]
    return csv_body(",".join(names), rows)


def to_json(cols: dict[str, list[Any]]) -> bytes:
    return json.dumps(cols).encode()


def failure(body: bytes, ctype: str, **kw: Any) -> PassValidationError:
    with pytest.raises(PassValidationError) as info:
        parse_pass(body, ctype, **kw)
    return info.value


# ------------------------------------------------------------------------------------------
# happy paths


def test_spec_example_csv() -> None:
    body = (
        b"time,bx,by,bz,mode,mtq\n"
        b"2026-03-20T00:00:00.000Z,-12050.113,2240.870,25001.402,earth,0\n"
        b"2026-03-20T00:00:10.000Z,-12310.520,2238.118,24890.007,earth,0\n"
    )
    tm = parse_pass(body, "text/csv; charset=utf-8")
    assert len(tm) == 2
    assert tm.time_unix.tolist() == [T0, T0 + 10.0]
    assert bits(tm.b_nT[1]) == bits(np.array([float("-12310.520"), 2238.118, 24890.007]))
    assert tm.mode.tolist() == ["earth", "earth"]
    assert tm.mtq is not None and tm.mtq.tolist() == [False, False]
    assert tm.quat_wxyz is None and tm.r_km is None and tm.temperature_C is None


def test_all_columns_csv_and_json_agree_bit_for_bit() -> None:
    cols = base_columns(6)
    a = parse_pass(to_csv(cols), CSV)
    b = parse_pass(to_json(cols), JSON)
    assert a.equals(b)
    assert content_hash(a) == content_hash(b)
    assert a.r_km is not None and a.v_km_s is not None and a.quat_wxyz is not None
    assert bits(a.r_km[:, 1]) == bits(np.array(cols["y"]))
    assert bits(a.v_km_s[:, 0]) == bits(np.array(cols["vx"]))
    assert a.temperature_C is not None
    assert bits(a.temperature_C) == bits(np.array(cols["temperature"]))
    assert a.mode.tolist() == cols["mode"]
    assert a.mtq is not None and a.mtq.tolist() == [bool(v) for v in cols["mtq"]]


ISO_CASES = [
    "2026-03-20T00:00:00Z",
    "2026-03-20T00:00:00.1Z",
    "2026-03-20T00:00:00.123456789Z",
    "2026-03-20t00:00:00.5z",
    "2026-03-20 00:00:00.25Z",
    "2026-03-20T01:00:00+01:00",
    "2026-03-19T19:30:00.75-04:30",
    "2026-03-20T05:30:00+0530",
    "2026-03-20T02:00:00+02",
    "2026-03-20T00:00:00.000",  # no offset: UTC
    "2026-03-20T00:00:00.1234567894Z",  # 10 digits: rounds the ns down
    "2026-03-20T00:00:00.1234567895Z",  # rounds the ns up
    "2024-02-29T23:59:59.999999999Z",  # leap day
    "1999-12-31T23:59:59.000001+00:00",
]


@pytest.mark.parametrize("text", ISO_CASES)
def test_iso_variants_are_exact(text: str) -> None:
    body = csv_body("time,bx,by,bz,mode", [f"{text},1,2,3,earth"])
    tm = parse_pass(body, CSV)
    assert tm.time_unix[0] == ref_unix(text)
    assert tm.time_unix[0].tobytes() == np.float64(ref_unix(text)).tobytes()


def test_equal_instants_give_equal_floats_and_match_unix_seconds() -> None:
    forms = [
        "2026-03-20T00:00:00.100Z",
        "2026-03-20T01:00:00.1+01:00",
        "2026-03-19T23:00:00.100000000-01:00",
        "2026-03-20 00:00:00.1000",
    ]
    tms = [parse_pass(csv_body("time,bx,by,bz,mode", [f"{f},1,2,3,e"]), CSV) for f in forms]
    values = {t.time_unix[0].tobytes() for t in tms}
    assert len(values) == 1
    unix = parse_pass(csv_body("time,bx,by,bz,mode", ["1773964800.1,1,2,3,e"]), CSV)
    assert unix.time_unix[0] == tms[0].time_unix[0] == float("1773964800.1")


def test_random_iso_times_against_fraction_reference() -> None:
    rng = np.random.default_rng(11)
    n = 3000
    base = T0 + np.sort(rng.uniform(0, 10 * 86400, n))
    texts = []
    for i, t in enumerate(base):
        d = dt.datetime.fromtimestamp(int(t), tz=dt.UTC) + dt.timedelta(seconds=i)
        nd = int(rng.integers(0, 13))
        frac = "".join(str(x) for x in rng.integers(0, 10, nd))
        zone = ["Z", "", "+00:00", "-07:00", "+0545", "+03", "z"][int(rng.integers(0, 7))]
        off = {"Z": 0, "": 0, "+00:00": 0, "-07:00": -7 * 60, "+0545": 345, "+03": 180, "z": 0}
        local = d + dt.timedelta(minutes=off[zone])
        texts.append(local.strftime("%Y-%m-%dT%H:%M:%S") + (f".{frac}" if nd else "") + zone)
    # times increase by construction (whole seconds advance by at least 1 each row)
    body = csv_body("time,bx,by,bz,mode", [f"{s},1,2,3,earth" for s in texts])
    tm = parse_pass(body, CSV)
    expected = np.array([ref_unix(s) for s in texts])
    assert bits(tm.time_unix) == bits(expected)
    # and the uniform-layout fast path on a regular 10 Hz column
    texts2 = [
        (dt.datetime(2026, 3, 20, tzinfo=dt.UTC) + dt.timedelta(milliseconds=100 * i)).strftime(
            "%Y-%m-%dT%H:%M:%S.%f"
        )[:-3]
        + "Z"
        for i in range(5000)
    ]
    tm2 = parse_pass(csv_body("time,bx,by,bz,mode", [f"{s},1,2,3,e" for s in texts2]), CSV)
    assert bits(tm2.time_unix) == bits(np.array([ref_unix(s) for s in texts2]))


def test_unix_seconds_column_is_nearest_double() -> None:
    vals = ["1773964800", "1773964800.1", "1.7739648002e9", "+1773964800.30000000001"]
    tm = parse_pass(csv_body("time,bx,by,bz,mode", [f"{v},1,2,3,e" for v in vals]), CSV)
    assert tm.time_unix.tolist() == [float(v) for v in vals]


def test_quaternion_within_tolerance_is_normalised() -> None:
    q = np.array([0.5, 0.5, 0.5, 0.5]) * 1.0004  # norm 1.0004 < 1 + 1e-3
    row = "2026-03-20T00:00:00Z,1,2,3,earth," + ",".join(repr(float(v)) for v in q)
    tm = parse_pass(csv_body("time,bx,by,bz,mode,qw,qx,qy,qz", [row]), CSV)
    assert tm.quat_wxyz is not None
    assert np.linalg.norm(tm.quat_wxyz[0]) == pytest.approx(1.0, abs=1e-15)
    assert tm.quat_wxyz[0] == pytest.approx([0.5] * 4, abs=1e-15)  # direction kept


def test_csv_variants_crlf_bom_quotes_blank_lines() -> None:
    body = (
        b'\xef\xbb\xbfmode,"time",bx,by,bz\r\n"earth",2026-03-20T00:00:00Z,1,2,3\r\n'
        b"\r\nsun,2026-03-20T00:00:01Z,4,5,6\r\n"
    )
    tm = parse_pass(body, "application/csv")
    assert tm.time_unix.tolist() == [T0, T0 + 1]
    assert tm.b_nT.tolist() == [[1, 2, 3], [4, 5, 6]]
    assert tm.mode.tolist() == ["earth", "sun"]


def test_fast_and_slow_csv_paths_agree() -> None:
    rng = np.random.default_rng(3)
    n = 2000
    tm = _random_telemetry(rng, n)
    body = write_pass_csv(tm)
    opts = Options(1e5, 1e-3, 10**7)
    fast = tio_csv._parse_csv_fast(body, tio_csv._csv_header(body), opts)
    slow = tio_csv._parse_csv_slow(body, tio_csv._csv_header(body), opts)
    assert fast.equals(slow)
    assert fast.equals(tm)


def test_valid_csv_takes_the_fast_path(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_slow_path(*args: object) -> None:
        raise AssertionError("the slow path was used for a valid pass")

    monkeypatch.setattr(tio_csv, "_parse_csv_slow", no_slow_path)
    tm = _random_telemetry(np.random.default_rng(8), 300)
    assert parse_pass(write_pass_csv(tm), CSV).equals(tm)
    assert parse_pass(write_pass_csv(tm, time_format="unix"), CSV).equals(tm)


def test_json_time_strings_may_be_unix_seconds() -> None:
    cols = base_columns(3)
    cols["time"] = ["1773964800", "1773964800.5", "1.773964801e9"]
    tm = parse_pass(to_json(cols), JSON)
    assert tm.time_unix.tolist() == [T0, T0 + 0.5, T0 + 1]


def test_npz_and_parquet_match_csv() -> None:
    cols = base_columns(5)
    ref = parse_pass(to_csv(cols), CSV)
    arrays = {k: np.array(v) for k, v in cols.items()}
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    assert parse_pass(buf.getvalue(), "application/x-npz").equals(ref)
    # datetime64 times and Unix-second times in NPZ
    a2 = dict(arrays, time=ref.time_unix.copy())
    buf = io.BytesIO()
    np.savez(buf, **a2)
    assert parse_pass(buf.getvalue(), "application/x-npz").equals(ref)
    a3 = dict(arrays, time=(ref.time_unix * 1e9).astype("int64").astype("datetime64[ns]"))
    buf = io.BytesIO()
    np.savez(buf, **a3)
    assert parse_pass(buf.getvalue(), "application/x-npz").equals(ref)
    table = pa.table(
        {
            k: (pa.array(v) if k != "mtq" else pa.array([bool(x) for x in v]))
            for k, v in cols.items()
        }
    )
    out = io.BytesIO()
    pq.write_table(table, out)
    assert parse_pass(out.getvalue(), "application/vnd.apache.parquet").equals(ref)
    ts = pa.array((ref.time_unix * 1000).astype("int64"), pa.timestamp("ms", tz="UTC"))
    out = io.BytesIO()
    pq.write_table(table.set_column(0, "time", ts), out)
    assert parse_pass(out.getvalue(), "application/x-parquet").equals(ref)


# ------------------------------------------------------------------------------------------
# validation rules: CSV and JSON, each naming row, line and column


def _mutate(cols: dict[str, list[Any]], column: str, row: int, value: Any) -> dict[str, Any]:
    out = {k: list(v) for k, v in cols.items()}
    out[column][row - 1] = value
    return out


VALUE_CASES = [
    # (column, 1-based row, bad value, error column, message fragment)
    ("by", 3, "abc", "by", "is not a number"),
    ("bx", 2, float("nan"), "bx", "NaN"),
    ("bz", 3, float("inf"), "bz", "infinite"),
    ("temperature", 2, float("-inf"), "temperature", "infinite"),
    ("bx", 2, 99_000.0, "bx,by,bz", "sensor range"),
    ("bz", 4, 1e300, "bx,by,bz", "sensor range"),  # no overflow warning either
    ("time", 3, "2026-03-20T00:00:10.000Z", "time", "duplicates"),
    ("time", 2, "2026-03-19T23:59:59Z", "time", "earlier"),
    ("time", 4, "2026-13-20T00:00:00Z", "time", "month out of range"),
    ("time", 3, "2026-02-30T00:00:00Z", "time", "day out of range"),
    ("time", 2, "2026-03-20T00:00:60Z", "time", "leap second"),
    ("time", 3, "yesterday", "time", "not an ISO 8601 time"),
    ("time", 4, "2026-03-20T00:00:30.000Q", "time", "not an ISO 8601 time"),
    ("time", 3, 1773964820.0, "time", "mixed formats"),
    ("mtq", 2, 2, "mtq", "0 or 1"),
    ("mode", 3, "", "mode", "empty mode label"),
    ("mode", 2, " earth", "mode", "whitespace"),
    ("qx", 3, 0.9, "qw,qx,qy,qz", "quaternion norm"),
    ("vz", 4, float("nan"), "vz", "NaN"),
]


@pytest.mark.parametrize(("column", "row", "value", "ecol", "fragment"), VALUE_CASES)
@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_value_rules(fmt: str, column: str, row: int, value: Any, ecol: str, fragment: str) -> None:
    cols = _mutate(base_columns(4), column, row, value)
    if fmt == "csv":
        if column == "bx" and value == 99_000.0:
            cols["by"][row - 1] = 50_000.0
        e = failure(to_csv(cols), CSV)
        assert e.line == row + 1
    else:
        if column == "bx" and value == 99_000.0:
            cols["by"][row - 1] = 50_000.0
        if column == "time" and isinstance(value, float):
            pass  # a number among ISO strings
        e = failure(to_json(cols), JSON)
        assert e.line is None
    assert e.row == row
    assert e.column == ecol
    assert fragment in str(e)
    assert f"row {row}" in str(e) and repr(ecol) in str(e)


def test_csv_message_format() -> None:
    cols = _mutate(base_columns(20), "by", 17, "abc")
    e = failure(to_csv(cols), CSV)
    assert str(e) == "row 17 (line 18), column 'by': 'abc' is not a number"


def test_empty_cells() -> None:
    for column in ("bx", "time", "mtq", "qw"):
        cols = _mutate(base_columns(4), column, 3, "")
        e = failure(to_csv(cols), CSV)
        assert (e.row, e.line, e.column) == (3, 4, column)
        assert "empty" in str(e)
        cols = _mutate(base_columns(4), column, 3, None)
        e = failure(to_json(cols), JSON)
        assert (e.row, e.column) == (3, column) and "empty" in str(e)


def test_first_problem_in_row_order_is_reported() -> None:
    cols = _mutate(base_columns(6), "bz", 5, "x")
    cols["bx"][3] = "y"  # row 4, earlier
    e = failure(to_csv(cols), CSV)
    assert (e.row, e.column) == (4, "bx")
    cols = _mutate(base_columns(6), "bz", 5, float("nan"))
    cols["time"][2] = cols["time"][1]  # duplicate at row 3, earlier than the NaN
    e = failure(to_csv(cols), CSV)
    assert (e.row, e.column) == (3, "time")


def test_mixed_time_formats_name_the_first_differing_row() -> None:
    cols = base_columns(5)
    cols["time"] = [T0, T0 + 1, "2026-03-20T00:00:02Z", T0 + 3, T0 + 4]
    for body, ctype in ((to_csv(cols), CSV), (to_json(cols), JSON)):
        e = failure(body, ctype)
        assert (e.row, e.column) == (3, "time") and "mixed" in str(e)


@pytest.mark.parametrize("fmt", ["csv", "json"])
def test_structure_rules(fmt: str) -> None:
    enc = to_csv if fmt == "csv" else to_json
    ctype = CSV if fmt == "csv" else JSON
    line = 1 if fmt == "csv" else None
    cols = base_columns(3)
    del cols["mode"]
    e = failure(enc(cols), ctype)
    assert (e.row, e.line, e.column) == (None, line, "mode") and "missing" in str(e)
    cols = dict(base_columns(3), foo=[1, 2, 3], bar=[1, 2, 3])
    e = failure(enc(cols), ctype)
    assert e.column == "foo,bar" and "'foo'" in str(e) and "'bar'" in str(e)
    cols = base_columns(3)
    del cols["qz"]
    e = failure(enc(cols), ctype)
    assert e.column == "qz" and "all 4 or none" in str(e)
    cols = base_columns(3)
    for c in ("y", "z", "vy"):
        del cols[c]
    e = failure(enc(cols), ctype)
    assert e.column == "y,z,vy" and "ephemeris" in str(e)
    cols = {k: [] for k in base_columns(3)}
    e = failure(enc(cols), ctype)
    assert "no data rows" in str(e)
    with pytest.raises(PassTooLarge):
        parse_pass(enc(base_columns(4)), ctype, max_samples=3)
    assert len(parse_pass(enc(base_columns(4)), ctype, max_samples=4)) == 4


def test_csv_header_rules() -> None:
    e = failure(b"2026-03-20T00:00:00Z,1,2,3,earth\n2026-03-20T00:00:01Z,1,2,3,earth\n", CSV)
    assert e.line == 1 and e.row is None and "header" in str(e)
    e = failure(b"", CSV)
    assert e.line == 1 and "header" in str(e)
    e = failure(b"time,bx,by,bx,mode\n", CSV)
    assert e.column == "bx" and "duplicate" in str(e)
    e = failure(b"time,bx,by,bz,mode\n", CSV)
    assert "no data rows" in str(e)


def test_csv_field_count_and_line_numbers() -> None:
    body = (
        b"time,bx,by,bz,mode\n"
        b"2026-03-20T00:00:00Z,1,2,3,earth\n"
        b"\n"
        b'2026-03-20T00:00:01Z,1,2,3,"two\nlines"\n'
        b"2026-03-20T00:00:02Z,1,2,3\n"
    )
    e = failure(body, CSV)
    assert (e.row, e.line, e.column) == (3, 6, "mode") and "expected 5 fields" in str(e)
    body = body.replace(b"2,3\n", b"2,3,earth\n").replace(b"00:02Z,1,", b"00:02Z,x,")
    e = failure(body, CSV)
    assert (e.row, e.line, e.column) == (3, 6, "bx")
    ok = body.replace(b"00:02Z,x,", b"00:02Z,1,")
    tm = parse_pass(ok, CSV)
    assert tm.mode.tolist() == ["earth", "two\nlines", "earth"]


def test_csv_invalid_utf8_is_located() -> None:
    body = (
        b"time,bx,by,bz,mode\n2026-03-20T00:00:00Z,1,2,3,earth\n2026-03-20T00:00:01Z,1,2,3,e\xff\n"
    )
    e = failure(body, CSV)
    assert (e.row, e.line, e.column) == (2, 3, "mode") and "UTF-8" in str(e)
    body = b"time,bx,by,bz,mode\r\n2026-03-20T00:00:00Z,1,2,3,earth\r\n\xff2026-03-20T00:00:01Z\r\n"
    e = failure(body, CSV)
    assert (e.row, e.line, e.column) == (2, 3, "time")


def test_json_specific_rules() -> None:
    cols = base_columns(4)
    cols["by"] = cols["by"][:3]
    e = failure(to_json(cols), JSON)
    assert (e.row, e.column) == (4, "by") and "3 values" in str(e)
    e = failure(b'{"time": [1], "time": [2]}', JSON)
    assert "duplicate" in str(e)
    e = failure(b"[1, 2]", JSON)
    assert "object" in str(e)
    e = failure(b'{"time": ', JSON)
    assert "not valid JSON" in str(e)
    cols = base_columns(4)
    cols["bx"][1] = True
    e = failure(to_json(cols), JSON)
    assert (e.row, e.column) == (2, "bx") and "not a number" in str(e)
    cols = base_columns(4)
    cols["bx"][1] = "1.5"  # quoted numbers are not numbers
    e = failure(to_json(cols), JSON)
    assert (e.row, e.column) == (2, "bx")
    cols = base_columns(4)
    cols["mode"][2] = 7
    e = failure(to_json(cols), JSON)
    assert (e.row, e.column) == (3, "mode")
    cols = base_columns(4)
    cols["mtq"] = [True, False, False, True]  # JSON booleans are accepted for mtq
    tm = parse_pass(to_json(cols), JSON)
    assert tm.mtq is not None and tm.mtq.tolist() == [True, False, False, True]


def test_bulk_format_rules() -> None:
    cols = base_columns(4)
    arrays = {k: np.array(v) for k, v in cols.items()}
    arrays["bz"] = arrays["bz"][:2]
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    e = failure(buf.getvalue(), "application/x-npz")
    assert (e.row, e.column) == (3, "bz")
    arrays = {k: np.array(v) for k, v in cols.items()}
    arrays["bx"] = np.array(["a", "b", "c", "d"])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    e = failure(buf.getvalue(), "application/x-npz")
    assert e.column == "bx" and "numeric" in str(e)
    table = pa.table({k: pa.array(v) for k, v in cols.items()})
    table = table.set_column(2, "by", pa.array([1.0, None, 3.0, 4.0]))
    out = io.BytesIO()
    pq.write_table(table, out)
    e = failure(out.getvalue(), "application/vnd.apache.parquet")
    assert (e.row, e.column) == (2, "by") and "empty" in str(e)
    with pytest.raises(PassTooLarge):
        parse_pass(out.getvalue(), "application/x-parquet", max_samples=3)
    e = failure(b"not parquet", "application/x-parquet")
    assert "Parquet" in str(e)
    e = failure(b"not npz", "application/x-npz")
    assert "NPZ" in str(e)


def test_unknown_content_type() -> None:
    with pytest.raises(UnsupportedContentType, match="text/csv"):
        parse_pass(b"time\n", "text/plain")
    assert not issubclass(UnsupportedContentType, PassValidationError)


def test_csv_too_large_in_slow_path() -> None:
    rows = [f"2026-03-20T00:00:{i:02d}Z,1,2,3,earth" for i in range(5)] + ["bad"]
    with pytest.raises(PassTooLarge):
        parse_pass(csv_body("time,bx,by,bz,mode", rows), CSV, max_samples=4)


# ------------------------------------------------------------------------------------------
# writers


def _random_floats(rng: np.random.Generator, n: int) -> np.ndarray:
    """Finite float64 of every kind: random bit patterns, subnormals, -0.0, huge, decimals."""
    raw = rng.integers(0, 2**63, n, dtype=np.int64).view(np.float64).copy()
    raw[~np.isfinite(raw)] = 1.0
    kinds = rng.integers(0, 5, n)
    raw[kinds == 1] = rng.normal(0, 3e4, n)[kinds == 1].round(3)
    raw[kinds == 2] = np.float64(5e-324) * rng.integers(1, 1000, n)[kinds == 2]
    raw[kinds == 3] = -0.0
    raw[kinds == 4] *= -1
    return raw


def _random_telemetry(rng: np.random.Generator, n: int) -> Telemetry:
    t = T0 + np.cumsum(rng.uniform(1e-3, 20.0, n))
    q, b = random_attitude_and_field(rng, n)
    return Telemetry(
        time_unix=t,
        b_nT=b,
        # minimal string width, as the parser produces
        mode=np.array(rng.choice(["earth", "sun", "safe, hold", 'q"uote', "Ωmega"], n).tolist()),
        quat_wxyz=q,
        r_km=_random_floats(rng, 3 * n).reshape(n, 3),
        v_km_s=_random_floats(rng, 3 * n).reshape(n, 3),
        mtq=rng.random(n) < 0.3,
        temperature_C=_random_floats(rng, n),
    )


@pytest.mark.parametrize("time_format", ["iso", "unix"])
def test_write_pass_csv_round_trips_bit_for_bit(time_format: str) -> None:
    rng = np.random.default_rng(17)
    for n in (1, 2, 500):
        tm = _random_telemetry(rng, n)
        body = write_pass_csv(tm, time_format=time_format)  # type: ignore[arg-type]
        back = parse_pass(body, CSV)
        assert back.equals(tm)
        assert content_hash(back) == content_hash(tm)


def test_write_pass_csv_chooses_short_exact_iso_times() -> None:
    t = np.array([T0, T0 + 0.1, T0 + 0.25])
    tm = Telemetry(time_unix=t, b_nT=np.zeros((3, 3)), mode=np.array(["earth"] * 3))
    text = write_pass_csv(tm).decode()
    assert text.splitlines()[2].startswith("2026-03-20T00:00:00.100Z,")
    t2 = T0 + np.arange(3) * 0.1  # floats that are not the nearest doubles of decimals
    tm2 = Telemetry(time_unix=t2, b_nT=np.zeros((3, 3)), mode=np.array(["earth"] * 3))
    assert parse_pass(write_pass_csv(tm2), CSV).equals(tm2)
    early = Telemetry(time_unix=np.array([2.0**-30]), b_nT=np.zeros((1, 3)), mode=np.array(["e"]))
    with pytest.raises(ValueError, match="unix"):
        write_pass_csv(early)
    assert parse_pass(write_pass_csv(early, time_format="unix"), CSV).equals(early)


def _export_cases(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    t = T0 + np.sort(rng.uniform(0, 3 * 86400, n))
    b = rng.normal(0, 3e4, (n, 3))
    b[: n // 4] = rng.integers(-100000, 100000, (n // 4, 3)) / 8.0 + 0.0625  # exact ties
    b[n // 4 : n // 2] = np.round(b[n // 4 : n // 2], 4)  # near-ties such as x.xxx5
    b[n // 2 : n // 2 + 10] = rng.uniform(-4e-4, 4e-4, (10, 3))  # -0.000
    b[n // 2 + 10] = [-0.0, 0.0, 999_999_999.9996]
    return t, b


def _ref_iso_ms(t: float) -> str:
    ms = round(Fraction(t) * 1000)
    d = dt.datetime(1970, 1, 1, tzinfo=dt.UTC) + dt.timedelta(milliseconds=ms)
    return d.strftime("%Y-%m-%dT%H:%M:%S.") + f"{ms % 1000:03d}Z"


def test_iter_samples_csv_matches_python_formatting() -> None:
    rng = np.random.default_rng(23)
    t, b = _export_cases(rng, 4000)
    out = b"".join(iter_samples_csv(t, b, chunk_rows=1000)).decode()
    expected = "time,bx,by,bz\n" + "".join(
        f"{_ref_iso_ms(float(t[i]))},{b[i, 0]:.3f},{b[i, 1]:.3f},{b[i, 2]:.3f}\n"
        for i in range(len(t))
    )
    assert out == expected
    assert (
        b"".join(iter_samples_csv(t, b, chunk_rows=7, header=False)).decode()
        == (expected.split("\n", 1)[1])
    )
    assert b"".join(iter_samples_csv(t[:0], b[:0])) == b"time,bx,by,bz\n"


def test_iter_samples_json_is_valid_json_with_the_same_values() -> None:
    rng = np.random.default_rng(29)
    t, b = _export_cases(rng, 3000)
    chunks = list(iter_samples_json(t, b, chunk_rows=512))
    assert len(chunks) > 4
    text = b"".join(chunks).decode()
    obj = json.loads(text)
    assert list(obj) == ["time", "bx", "by", "bz"]
    assert obj["time"] == [_ref_iso_ms(float(v)) for v in t]
    for j, c in enumerate(("bx", "by", "bz")):
        assert re.findall(rf'"{c}":\[([^\]]*)\]', text)[0].split(",") == [
            f"{v:.3f}" for v in b[:, j]
        ]
    assert json.loads(b"".join(iter_samples_json(t[:0], b[:0]))) == {
        "time": [],
        "bx": [],
        "by": [],
        "bz": [],
    }
    assert b"".join(iter_samples_json(t, b, chunk_rows=7)).decode() == text


def test_export_rejects_unwritable_values() -> None:
    with pytest.raises(ValueError):
        list(iter_samples_csv([T0], [[np.nan, 0, 0]]))
    with pytest.raises(ValueError):
        list(iter_samples_csv([T0, T0 + 1], [[0, 0, 0]]))
