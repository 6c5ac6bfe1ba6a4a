"""The JSON fast path (app.telemetry_io.json_arrays) against the standard decoder: whatever it
reads equals ``json.loads`` bit for bit, and whatever the decoder refuses (or reads into
something other than finite numbers / plain strings) it leaves to the decoder (None)."""

from __future__ import annotations

import json
import re
from typing import Any

import numpy as np
import pytest

from app.telemetry_io import PassValidationError, json_arrays, parse_pass
from app.telemetry_io import json as tio_json
from app.telemetry_io.json_arrays import read_numbers, read_strings
from tests.helpers.factories import make_telemetry, telemetry_json

NUMBER_CASES = [
    "[]", "[ ]", "[0]", "[-0]", "[1,2,3]", "[1, 2 ,3 ]", "[\n1,\t2\r\n]", "[1.5e3,-2E-4,0.25]",
    "[1e+5]", "[12345678901234567890123]", "[0.1,0.2,0.30000000000000004]",
    "[5e-324]", "[1.7976931348623157e308]", "[1e400]", "[-1e400]",
    "[01]", "[-01]", "[1.]", "[.5]", "[-.5]", "[+1]", "[1e]", "[1e+]", "[1.2.3]", "[1e5e3]",
    "[1e5.3]", "[1-2]", "[--1]", "[1,,2]", "[,1]", "[1,]", "[1 2]", "[1e05]", "[0e0]",
    "[1.0E+05]", "[NaN]", "[Infinity]", "[true]", "[null]", "[1,[2]]", "[\"1\"]", "[0x10]",
    "[1_000]", "[1 ,2, 3]", "[ -1 ]", "[- 1]", "[1 .5]", "[1e 5]",
]  # fmt: skip


def _decoded(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return None


@pytest.mark.parametrize("text", NUMBER_CASES)
def test_numbers_agree_with_the_decoder(text: str) -> None:
    body = ('{"bx":' + text + "}").encode()
    got = read_numbers(body, 6)
    want = _decoded(text)
    plain = (
        isinstance(want, list)
        and all(type(v) in (int, float) for v in want)
        and bool(np.isfinite(np.array(want, dtype=np.float64)).all())
    )
    negative_zero = re.search(r"-0(?![0-9])", text) is not None  # left to the decoder
    if got is None:
        assert not plain or negative_zero, f"{text} is plain: the fast path must read it"
        return
    assert plain, f"{text}: the decoder gives {want!r}, the fast path must leave it"
    values, end = got
    assert body[end:] == b"}"
    np.testing.assert_array_equal(values, np.array(want, dtype=np.float64), strict=True)
    assert values.view(np.int64).tolist() == np.array(want, np.float64).view(np.int64).tolist()


@pytest.mark.parametrize("block_bytes", [7, 64, 1 << 20])
def test_random_numbers_round_trip_bit_for_bit(monkeypatch, block_bytes: int) -> None:
    monkeypatch.setattr(json_arrays, "_BLOCK_BYTES", block_bytes)  # blocks split at commas
    rng = np.random.default_rng(7)
    x = np.concatenate(
        [rng.normal(0, 3e4, 5000), rng.standard_cauchy(5000) * 1e-300, rng.normal(0, 1e300, 100)]
    )
    texts = [repr(v) for v in x.tolist()] + [f"{v:.3f}" for v in x[:5000]] + ["7", "-12"]
    body = ("[" + ", ".join(texts) + "]").encode()
    got = read_numbers(body, 0)
    assert got is not None
    want = np.array(json.loads(body), dtype=np.float64)
    assert got[0].view(np.int64).tolist() == want.view(np.int64).tolist()
    for bad in (b"[1,2,,3]", b"[1,2,3,]", b"[1,2 3,4]", b"[1,2,03,4]"):
        assert read_numbers(bad, 0) is None and _decoded(bad.decode()) is None


STRING_CASES = [
    '[]', '[ ]', '["a"]', '["a","b"]', '[ "a" , "b" ]', '["", ""]', '["2026-03-20T00:00:00Z"]',
    '["é"]', '["a\\"b"]', '["a\\nb"]', '["a]"]', '["a", "]", "b"]', '["a" "b"]', '["a",]',
    '[,"a"]', '["a",,"b"]', '["a\tb"]', '["a", 1]', '["a", null]', '[x"a"]', '["a"x]',
    '["a" , , "b"]', '["[", "{"]',
]  # fmt: skip


@pytest.mark.parametrize("block_bytes", [1, 3, 1 << 18])
@pytest.mark.parametrize("text", STRING_CASES)
def test_strings_agree_with_the_decoder(monkeypatch, text: str, block_bytes: int) -> None:
    monkeypatch.setattr(json_arrays, "_BLOCK_BYTES", block_bytes)  # blocks cut after a quote
    body = ('{"mode":' + text + "}").encode()
    got = read_strings(body, 8)
    want = _decoded(text)
    if got is None:
        return  # the decoder reads it (or refuses it) as before
    assert isinstance(want, list) and all(type(v) is str for v in want), text
    arr, end = got
    assert body[end:] == b"}"
    assert arr.to_pylist() == want


@pytest.mark.parametrize("block_bytes", [1, 5, 64, 1 << 18])
def test_random_strings_in_blocks_agree_with_the_decoder(monkeypatch, block_bytes: int) -> None:
    """Strings that start or end with a comma or a blank, empty ones, non-ASCII ones, with
    blanks around the separators: cut into blocks anywhere, read as the decoder reads them."""
    monkeypatch.setattr(json_arrays, "_BLOCK_BYTES", block_bytes)
    rng = np.random.default_rng(9)
    pieces = [",", ", ", "a", "b,", "Ωm", "2026-03-20T00:00:00Z", "", "[", "{x}", "é,é"]
    values = ["".join(rng.choice(pieces, rng.integers(0, 4))) for _ in range(3000)]
    seps = [rng.choice([",", ", ", " ,", "\n,\t"]) for _ in values[1:]]
    rest = zip(seps, values[1:], strict=True)
    text = '["' + values[0] + '"' + "".join(s + '"' + v + '"' for s, v in rest)
    body = (text + " ]").encode()
    got = read_strings(body, 0)
    want = json.loads(body)
    if any(" " in v for v in values):
        assert got is None or got[0].to_pylist() == want  # blanks inside: the decoder's
        values = [v.replace(" ", "") for v in values]
        body = body.replace(b" ", b"")
        got = read_strings(body, 0)
        want = json.loads(body)
    assert got is not None and got[0].to_pylist() == want and got[1] == len(body)
    assert got[0].num_chunks > (1 if block_bytes < 1000 else 0)
    for bad in (b'["a",,"b"]', b'["a" "b"]', b'["a",]', b'[,"a"]', b'["a","b]'):
        assert read_strings(bad, 0) is None


def test_invalid_utf8_strings_are_left_to_the_decoder() -> None:
    assert read_strings(b'["\xff"]', 0) is None


def test_a_json_pass_parses_the_same_with_and_without_the_fast_path(monkeypatch) -> None:
    tm = make_telemetry(n=500, modes=("earth", "sun"), quaternions=True)
    for time_format in ("iso", "unix"):
        body = telemetry_json(tm, time_format=time_format)
        fast = parse_pass(body, "application/json")
        monkeypatch.setattr(tio_json, "_fast_member", lambda *a: None)
        slow = parse_pass(body, "application/json")
        monkeypatch.undo()
        for name in ("time_unix", "b_nT", "quat_wxyz"):
            a, b = getattr(fast, name), getattr(slow, name)
            assert a.tobytes() == b.tobytes(), name
        assert fast.mode.tolist() == slow.mode.tolist()


@pytest.mark.parametrize("mode", ["[]", "[ ]", '["e"]'])
def test_an_ascii_body_of_fast_arrays_is_never_decoded_to_text(monkeypatch, mode: str) -> None:
    """Arrays the fast path reads (an empty ``mode`` too) leave the body's bytes undecoded;
    the answer is the decoder path's."""
    body = ('{"time":[1.5,2.5],"bx":[0.0,1],"by":[0,0],"bz":[0,0],"mode":' + mode + "}").encode()
    with pytest.raises(PassValidationError) as slow:
        monkeypatch.setattr(tio_json, "_fast_member", lambda *a: None)
        parse_pass(body, "application/json")
    monkeypatch.undo()

    def no_text(body: bytes) -> str:
        raise AssertionError("the body was decoded to text")

    monkeypatch.setattr(tio_json, "_decode_text", no_text)
    with pytest.raises(PassValidationError) as fast:
        parse_pass(body, "application/json")
    assert str(fast.value) == str(slow.value)
    assert fast.value.column == "mode" and fast.value.row == (2 if mode == '["e"]' else 1)
