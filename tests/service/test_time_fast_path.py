"""The ``Z`` fast path of ISO 8601 times (Arrow's cast, app.telemetry_io.times.utc_iso_ns)
against the exact parser (``iso_sec_ns``), cell by cell: whenever the fast path answers, its
nanoseconds are the exact parser's; it answers for every cell of its layout that the exact
parser accepts and for no cell the exact parser refuses. Then through whole CSV passes: values
identical and the precise error still reported past the first Arrow batch.
"""

from __future__ import annotations

import re

import numpy as np
import pyarrow as pa
import pytest

from app.telemetry_io import PassValidationError, parse_pass
from app.telemetry_io.errors import CellError
from app.telemetry_io.times import iso_sec_ns, utc_iso_ns

_FAST_LAYOUT = re.compile(
    r"[0-9]{4}-[0-9]{2}-[0-9]{2}[T ][0-9]{2}:[0-9]{2}:[0-9]{2}(\.[0-9]{1,9})?Z", re.ASCII
)
_MUTATIONS = ["/", ":", "a", " ", "+", "-", ".", "Z", "z", "T", "0", "9", "\u00e9", "\u0663", ""]


def _exact_ns(text: str) -> int | None:
    try:
        sec, ns = iso_sec_ns(pa.array([text], pa.string()), "time")
    except CellError:
        return None
    return int(sec[0]) * 1_000_000_000 + int(ns[0])


def _random_times(rng: np.random.Generator, count: int) -> list[str]:
    """ISO-like cells: fields sometimes out of range, 0-10 fraction digits, any separator and
    zone form, a third with one byte replaced, dropped or doubled."""
    out = []
    for _ in range(count):
        years = [1899, 1900, 1970, 2024, 2026, 2199, 2200, int(rng.integers(0, 10_000))]
        year = int(rng.choice(years))
        # each field in range nine times in ten, else anywhere in its two digits' span
        month, day, hour, minute, second = (
            int(rng.integers(lo, hi) if rng.random() < 0.9 else rng.integers(0, wide))
            for lo, hi, wide in ((1, 13, 14), (1, 29, 33), (0, 24, 26), (0, 60, 62), (0, 60, 62))
        )
        nfrac = int(rng.integers(0, 11))
        frac = "".join(str(d) for d in rng.integers(0, 10, nfrac))
        sep = str(rng.choice(["T", "T", "T", " ", "t"]))
        zone = str(rng.choice(["Z", "Z", "Z", "Z", "z", "", "+00:00", "-07:30", "+0545", "+03"]))
        text = f"{year:04d}-{month:02d}-{day:02d}{sep}{hour:02d}:{minute:02d}:{second:02d}"
        text += (f".{frac}" if nfrac else "") + zone
        if rng.random() < 0.33:
            i = int(rng.integers(0, len(text)))
            m = str(rng.choice(_MUTATIONS))
            text = text[:i] + (m if rng.random() < 0.8 else text[i] * 2) + text[i + 1 :]
        out.append(text)
    return out


def test_fast_path_agrees_with_the_exact_parser_cell_by_cell() -> None:
    rng = np.random.default_rng(20261215)
    texts = _random_times(rng, 9000)
    taken = refused = 0
    for text in texts:
        fast = utc_iso_ns(pa.array([text], pa.string()))
        exact = _exact_ns(text)
        if exact is None:
            assert fast is None, text  # never a value where the exact parser refuses
            refused += 1
            continue
        expect_fast = _FAST_LAYOUT.fullmatch(text) is not None
        assert (fast is not None) == expect_fast, text
        if fast is not None:
            assert int(fast[0]) == exact, text
            taken += 1
    # both sides are exercised in earnest
    assert taken > 1000 and refused > 1000, (taken, refused)


@pytest.mark.parametrize("nfrac", [0, 1, 3, 6, 9])
def test_a_uniform_column_takes_the_fast_path_with_exact_values(nfrac: int) -> None:
    rng = np.random.default_rng(nfrac)
    t_ns = np.sort(rng.integers(-2_208_988_800, 7_258_118_399, 20_000)) * 10**9
    t_ns += rng.integers(0, 10**9, t_ns.size) // 10 ** (9 - nfrac) * 10 ** (9 - nfrac)
    text = np.datetime_as_string(t_ns.astype("datetime64[ns]"), unit="ns")
    cells = [s[: 20 + nfrac] if nfrac else s[:19] for s in text.tolist()]
    cells = [c + "Z" for c in cells]
    arr = pa.array(cells, pa.string())
    fast = utc_iso_ns(arr)
    assert fast is not None
    sec, ns = iso_sec_ns(arr, "time")
    assert np.array_equal(fast, sec * 1_000_000_000 + ns)
    assert np.array_equal(fast, t_ns)


@pytest.mark.parametrize(
    "odd",
    [
        "2026-03-20T00:00:01.50Z",  # another length
        "2026-03-20T00:00:01.5z",  # lower-case zone
        "2026-02-29T00:00:01.5Z",  # no such day
        "2200-01-01T00:00:00.0Z",  # after 2199
        "2026-03-20T00:00:60.0Z",  # leap second
        "2026-03-20T00:00:01.5+0",  # not a zone
    ],
)
def test_one_odd_cell_sends_the_column_to_the_exact_parser(odd: str) -> None:
    cells = [f"2026-03-20T00:00:0{i % 10}.{i % 10}Z" for i in range(1000)]
    cells[617] = odd
    assert utc_iso_ns(pa.array(cells, pa.string())) is None


def test_empty_and_null_columns_are_not_taken() -> None:
    assert utc_iso_ns(pa.array([], pa.string())) is None
    assert utc_iso_ns(pa.array(["2026-03-20T00:00:00Z", None], pa.string())) is None


def _csv(times: list[str]) -> bytes:
    rows = [f"{t},{1000 + i % 7}.5,-200.25,3000,earth" for i, t in enumerate(times)]
    return ("time,bx,by,bz,mode\n" + "\n".join(rows) + "\n").encode()


def _z_times(n: int) -> list[str]:
    base = np.datetime64("2026-03-20T00:00:00", "ms")
    stamps = np.datetime_as_string(base + np.arange(n) * np.timedelta64(100, "ms"), unit="ms")
    return [s + "Z" for s in stamps.tolist()]


def test_csv_pass_times_are_those_of_the_exact_parser() -> None:
    times = _z_times(200_000)  # several Arrow batches and slices
    tm = parse_pass(_csv(times), "text/csv")
    sec, ns = iso_sec_ns(pa.array(times, pa.string()), "time")
    assert tm.time_unix.tobytes() == (sec + ns / 1e9).tobytes()


def test_a_bad_time_past_the_first_batch_is_reported_precisely() -> None:
    times = _z_times(150_000)
    times[123_456] = times[123_456][:8] + "31" + times[123_456][10:]  # 2026-03-31: fine
    times[140_001] = "2026-02-30" + times[140_001][10:]
    with pytest.raises(PassValidationError) as err:
        parse_pass(_csv(times), "text/csv")
    e = err.value
    assert (e.row, e.line, e.column) == (140_002, 140_003, "time")
    assert "day out of range for the month" in e.reason


def test_iso_after_unix_seconds_is_still_a_mix_of_formats() -> None:
    n = 150_000
    times = [f"{1_773_964_800 + i / 10:.1f}" for i in range(n)]
    times[-1] = "2026-03-21T00:00:00.000Z"
    with pytest.raises(PassValidationError) as err:
        parse_pass(_csv(times), "text/csv")
    assert err.value.row == n and "mixed formats" in err.value.reason
