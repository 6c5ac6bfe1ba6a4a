"""The compressed columnar sample codec and the content hash (app/storage/codec.py).

Round trips are checked bit for bit (``Telemetry.equals``) on randomised inputs drawn with a
numpy RNG; the header is read back with an independent ``struct`` reading of the documented
layout, and the content hash is recomputed from its documented definition with ``hashlib``.
"""

from __future__ import annotations

import hashlib
import struct

import numpy as np
import pytest

from app.storage import content_hash, decode_telemetry, encode_telemetry
from app.storage.codec import FORMAT_VERSION, describe_blob
from app.telemetry_io import parse_pass, write_pass_csv
from calib_core import Telemetry

T0 = 1_773_964_800.0
BITS, DECIMAL = 1, 2


def _any_floats(rng: np.random.Generator, n: int) -> np.ndarray:
    """Every kind of float64, NaN payloads and infinities included."""
    out = rng.integers(0, 2**64, n, dtype=np.uint64).view(np.float64).copy()
    k = rng.integers(0, 8, n)
    out[k == 1] = -0.0
    out[k == 2] = 0.0
    out[k == 3] = np.float64(5e-324) * rng.integers(1, 2**40, n)[k == 3]  # subnormals
    out[k == 4] = rng.choice([np.inf, -np.inf, np.nan, 1.7976931348623157e308], n)[k == 4]
    out[k == 5] = rng.normal(0, 3e4, n)[k == 5].round(3)
    return out


def _telemetry(rng: np.random.Generator, n: int, *, full: bool = True) -> Telemetry:
    t = T0 + np.cumsum(rng.exponential(0.1, n))
    kinds = ["earth", "sun", "safe", "Ωmega-mode", "a" * 40, "x"]
    modes = np.array(rng.choice(kinds, n).tolist()) if n else np.array([], dtype=str)
    return Telemetry(
        time_unix=t,
        b_nT=_any_floats(rng, 3 * n).reshape(n, 3),
        mode=modes,
        quat_wxyz=_any_floats(rng, 4 * n).reshape(n, 4) if full else None,
        r_km=_any_floats(rng, 3 * n).reshape(n, 3) if full else None,
        v_km_s=_any_floats(rng, 3 * n).reshape(n, 3) if full else None,
        mtq=(rng.random(n) < 0.5) if full else None,
        temperature_C=_any_floats(rng, n) if full else None,
    )


def _realistic_day(rng: np.random.Generator, n: int = 864_000) -> Telemetry:
    """10 Hz orbit-like field: sums of sinusoids of 20-40 uT at the ~5,900 s orbital period
    (and harmonics), 10 nT Gaussian noise, written with 3 decimals, parsed from CSV text."""
    t_rel = np.arange(n) * 0.1
    w = 2 * np.pi / 5900.0
    b = np.stack(
        [
            30000 * np.sin(w * t_rel) + 4000 * np.sin(2 * w * t_rel + 0.3),
            20000 * np.cos(w * t_rel + 1.0) + 2500 * np.cos(3 * w * t_rel),
            38000 * np.sin(w * t_rel + 2.0) + 1500 * np.sin(2 * w * t_rel),
        ],
        axis=1,
    )
    b = np.round(b + rng.normal(0, 10.0, (n, 3)), 3)
    mode = np.where((t_rel // 3600) % 6 == 5, "sun", "earth")
    return Telemetry(
        time_unix=np.round(T0 + t_rel, 1),
        b_nT=b,
        mode=mode,
        mtq=rng.random(n) < 0.01,
    )


@pytest.mark.parametrize("seed", range(12))
def test_round_trip_arbitrary_floats(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.choice([1, 2, 3, 17, 1000, 5000]))
    tm = _telemetry(rng, n, full=bool(seed % 3))
    blob = encode_telemetry(tm)
    back = decode_telemetry(blob)
    assert back.equals(tm)
    assert content_hash(back) == content_hash(tm)


def test_round_trip_edge_shapes() -> None:
    empty = Telemetry(time_unix=np.empty(0), b_nT=np.empty((0, 3)), mode=np.array([], dtype=str))
    assert decode_telemetry(encode_telemetry(empty)).equals(empty)
    one = Telemetry(
        time_unix=np.array([-0.0]),
        b_nT=np.array([[np.nan, -np.inf, 5e-324]]),
        mode=np.array(["earth"], dtype="<U12"),  # wider than its labels: the width is kept
        mtq=np.array([True]),
    )
    back = decode_telemetry(encode_telemetry(one))
    assert back.equals(one) and back.mode.dtype == np.dtype("<U12")
    const = Telemetry(
        time_unix=T0 + np.arange(50.0), b_nT=np.ones((50, 3)), mode=np.array(["e"] * 50)
    )
    assert decode_telemetry(encode_telemetry(const)).equals(const)


def test_round_trip_decimals_and_irregular_times() -> None:
    rng = np.random.default_rng(99)
    n = 4000
    for k in range(10):
        vals = np.round(rng.normal(0, 1e4, (n, 3)), k)
        t = np.round(T0 + np.cumsum(rng.uniform(0.001, 5, n)), min(k, 6))
        t = np.unique(t)
        tm = Telemetry(time_unix=t, b_nT=vals[: t.size], mode=np.array(["earth"] * t.size))
        blob = encode_telemetry(tm)
        assert decode_telemetry(blob).equals(tm)
        d = {e["name"]: e for e in describe_blob(blob)}
        assert d["bx"]["codec"] == DECIMAL and d["bx"]["decimals"] <= k


def test_many_modes_and_alternating_runs() -> None:
    rng = np.random.default_rng(7)
    n = 3000
    labels = [f"mode-{i}" for i in range(300)] + ["ünïcode", "日本"]
    mode = np.array(rng.choice(labels, n).tolist())
    tm = Telemetry(time_unix=T0 + np.arange(n) * 0.5, b_nT=rng.normal(size=(n, 3)), mode=mode)
    assert decode_telemetry(encode_telemetry(tm)).equals(tm)


def test_codec_choice() -> None:
    rng = np.random.default_rng(1)
    tm = _realistic_day(rng, 20_000)
    d = {e["name"]: e for e in describe_blob(encode_telemetry(tm))}
    assert d["time"]["codec"] == DECIMAL and d["time"]["decimals"] == 1
    assert d["time"]["order"] == 2 and d["time"]["planes"] == 0  # a regular step costs nothing
    assert d["bx"]["codec"] == DECIMAL and d["bx"]["decimals"] == 3
    noisy = _telemetry(rng, 1000)
    d = {e["name"]: e for e in describe_blob(encode_telemetry(noisy))}
    assert d["bx"]["codec"] == BITS  # NaN/inf/random bits: no decimal form


def test_bytes_per_sample_on_realistic_10hz_data() -> None:
    """A day at 10 Hz, parsed from 3-decimal CSV text: far below raw float64 (32 B/sample)."""
    rng = np.random.default_rng(2026)
    tm = _realistic_day(rng)
    parsed = parse_pass(write_pass_csv(tm), "text/csv")
    assert parsed.equals(tm)
    blob = encode_telemetry(parsed)
    per_sample = len(blob) / len(parsed)
    # required <= 16; the 10 nT noise at 1 pT resolution alone carries ~3 x 2 bytes/sample
    assert per_sample < 16.0
    assert per_sample < 8.0
    assert decode_telemetry(blob).equals(parsed)


def test_header_layout_is_as_documented() -> None:
    rng = np.random.default_rng(4)
    tm = _telemetry(rng, 10)
    blob = encode_telemetry(tm)
    magic, version, flags, ncols, nrows, dir_len = struct.unpack_from("<4sBBHQI", blob, 0)
    assert (magic, version, flags, nrows) == (b"MBTC", FORMAT_VERSION, 0, 10)
    assert ncols == 17  # time, bx, by, bz, mode, 4 quaternion, 6 ephemeris, mtq, temperature
    pos, names, total = 20, [], 0
    for _ in range(ncols):
        ln = blob[pos]
        names.append(blob[pos + 1 : pos + 1 + ln].decode())
        pos += 1 + ln
        _codec, _k, order, _planes, _aux, _raw, stored = struct.unpack_from("<BBBBIQQ", blob, pos)
        pos += 24 + 8 * order
        total += stored
    assert pos == 20 + dir_len
    assert len(blob) == 20 + dir_len + total
    assert names[:5] == ["time", "bx", "by", "bz", "mode"]


def test_corrupt_blobs_are_rejected() -> None:
    rng = np.random.default_rng(5)
    blob = encode_telemetry(_telemetry(rng, 100))
    with pytest.raises(ValueError, match="magic"):
        decode_telemetry(b"XXXX" + blob[4:])
    with pytest.raises(ValueError, match="version"):
        decode_telemetry(blob[:4] + bytes([99]) + blob[5:])
    with pytest.raises(ValueError):
        decode_telemetry(blob[:-10])
    with pytest.raises(ValueError):
        decode_telemetry(blob + b"\0")
    flipped = bytearray(blob)
    flipped[len(blob) // 2] ^= 0x55
    with pytest.raises(ValueError):
        decode_telemetry(bytes(flipped))


def _reference_hash(tm: Telemetry) -> str:
    """The documented canonical serialisation, written out independently."""
    h = hashlib.sha256(b"magbias.samples.v1\0" + struct.pack("<Q", len(tm)))

    def floats(name: str, a: np.ndarray) -> None:
        h.update(name.encode() + b"\0" + np.ascontiguousarray(a, "<f8").tobytes())

    floats("time", tm.time_unix)
    for j, c in enumerate(("bx", "by", "bz")):
        floats(c, tm.b_nT[:, j])
    runs: list[tuple[str, int]] = []
    for m in tm.mode.tolist():
        if runs and runs[-1][0] == m:
            runs[-1] = (m, runs[-1][1] + 1)
        else:
            runs.append((m, 1))
    h.update(b"mode\0" + struct.pack("<Q", len(runs)))
    for label, count in runs:
        b = label.encode()
        h.update(struct.pack("<I", len(b)) + b + struct.pack("<Q", count))
    if tm.quat_wxyz is not None:
        for j, c in enumerate(("qw", "qx", "qy", "qz")):
            floats(c, tm.quat_wxyz[:, j])
    if tm.r_km is not None and tm.v_km_s is not None:
        for j, c in enumerate(("x", "y", "z")):
            floats(c, tm.r_km[:, j])
        for j, c in enumerate(("vx", "vy", "vz")):
            floats(c, tm.v_km_s[:, j])
    if tm.mtq is not None:
        h.update(b"mtq\0" + tm.mtq.astype(np.uint8).tobytes())
    if tm.temperature_C is not None:
        floats("temperature", tm.temperature_C)
    return h.hexdigest()


def test_content_hash_definition_and_sensitivity() -> None:
    rng = np.random.default_rng(6)
    tm = _telemetry(rng, 200)
    assert content_hash(tm) == _reference_hash(tm)
    lean = _telemetry(rng, 50, full=False)
    assert content_hash(lean) == _reference_hash(lean)
    wide = Telemetry(time_unix=lean.time_unix, b_nT=lean.b_nT, mode=lean.mode.astype("<U64"))
    assert content_hash(wide) == content_hash(lean)  # the numpy string width does not count
    b = lean.b_nT.copy()
    b[10, 1] = np.nextafter(b[10, 1], np.inf)
    changed = Telemetry(time_unix=lean.time_unix, b_nT=b, mode=lean.mode)
    assert content_hash(changed) != content_hash(lean)
    z = Telemetry(time_unix=np.array([T0]), b_nT=np.zeros((1, 3)), mode=np.array(["e"]))
    nz = Telemetry(time_unix=np.array([T0]), b_nT=-np.zeros((1, 3)), mode=np.array(["e"]))
    assert content_hash(z) != content_hash(nz)  # -0.0 is different data


def test_housekeeping_columns_round_trip_and_version_1_still_loads() -> None:
    rng = np.random.default_rng(11)
    tm = _telemetry(rng, 500)
    tm.hk = {"hk_mtq_x_A": rng.normal(size=500), "hk_battery_A": np.round(rng.normal(size=500), 3)}
    out = decode_telemetry(encode_telemetry(tm))
    assert out.equals(tm) and sorted(out.hk) == ["hk_battery_A", "hk_mtq_x_A"]
    assert content_hash(out) == content_hash(tm)
    plain = _telemetry(rng, 200)
    v2 = encode_telemetry(plain)
    assert v2[4] == 2
    v1 = v2[:4] + bytes([1]) + v2[5:]  # the layout is unchanged for passes without hk_*
    assert decode_telemetry(v1).equals(plain)


@pytest.mark.parametrize("seed", [3, 4])
@pytest.mark.parametrize("full", [True, False])
def test_encode_pass_gives_what_each_step_gives_alone(seed: int, full: bool) -> None:
    """The upload's encoding (columns and mode runs made once; hash, tiles and each column's
    encoding as tasks of helper threads) is byte for byte the separate steps' result."""
    from app.services import summaries
    from app.services.passes import encode_pass
    from app.storage.codec import mode_runs

    rng = np.random.default_rng(seed)
    tm = _telemetry(rng, 5000, full=full)
    tm.b_nT = rng.normal(0, 3e4, (5000, 3)).round(3)  # finite, as every stored pass
    tm.b_nT[::97, 1] = np.nan  # gaps in one axis
    if full:
        tm.hk = {"hk_bus_V": _any_floats(rng, 5000)}
        tm.onboard_bias_nT = rng.normal(0, 100, (5000, 3)).round(2)
    blob, digest, tiles = encode_pass(tm, mode_runs(tm.mode))
    assert blob == encode_telemetry(tm)
    assert digest == content_hash(tm)
    alone = summaries.compute(tm)
    assert len(tiles) == len(alone) == len(summaries.LEVELS_S)
    for a, b in zip(tiles, alone, strict=True):
        assert (a.level_s, a.modes, a.onboard_included) == (b.level_s, b.modes, b.onboard_included)
        assert a.tiles.tobytes() == b.tiles.tobytes()
    assert decode_telemetry(blob).equals(tm)


def test_prepared_pass_modes_are_the_distinct_labels_sorted() -> None:
    """The upload stores the modes found from its mode runs: those of a pass over every
    sample (``Telemetry.modes_present``), for alternating runs and labels out of order."""
    from app.services.passes import prepare_pass

    labels = ["sun", "earth", "safe", "earth", "Z-mode", "sun", "earth"]
    rows = [
        f"{1_773_964_800 + i:.1f},{1000 + i},{-200 - i},{3000 + i},{labels[i // 5 % len(labels)]}"
        for i in range(5 * len(labels) * 3)
    ]
    body = ("time,bx,by,bz,mode\n" + "\n".join(rows) + "\n").encode()
    prepared = prepare_pass(
        body, "text/csv", sensor_range_nT=1e5, quaternion_tolerance=1e-3, max_samples=10_000
    )
    assert prepared.modes == prepared.telemetry.modes_present == ["Z-mode", "earth", "safe", "sun"]
