"""Test data factories: spacecraft payloads, synthetic passes (CSV/JSON/Telemetry), keys.

Every factory has defaults and takes overrides; names are unique per call so that tests never
collide.
"""

from __future__ import annotations

import itertools
import json
from typing import Any

import numpy as np

from calib_core import Telemetry, iso_to_unix, unix_to_iso_array

#: ISS element set (CelesTrak example, valid checksums); catalogue number 25544
TLE_ISS = [
    "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927",
    "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537",
]
T0_UNIX = iso_to_unix("2026-03-20T00:00:00Z")

_counter = itertools.count(1)


def tle_checksum(line: str) -> int:
    return sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in line[:68]) % 10


def with_checksum(line68: str) -> str:
    assert len(line68) == 68
    return line68 + str(tle_checksum(line68))


def tle_variant(epoch_day: float = 264.51782528, norad: int = 25544) -> list[str]:
    """The ISS TLE with another epoch (day of 2008) and/or catalogue number, valid checksums."""
    l1 = TLE_ISS[0][:68]
    l2 = TLE_ISS[1][:68]
    l1 = l1[:2] + f"{norad:05d}" + l1[7:20] + f"{epoch_day:012.8f}" + l1[32:]
    l2 = l2[:2] + f"{norad:05d}" + l2[7:]
    return [with_checksum(l1), with_checksum(l2)]


def spacecraft_payload(**overrides: Any) -> dict[str, Any]:
    body: dict[str, Any] = {
        "name": f"SAT-{next(_counter)}",
        "norad_id": 25544,
        "tle": list(TLE_ISS),
    }
    body.update(overrides)
    return {k: v for k, v in body.items() if v is not None}


def random_attitude_and_field(rng: np.random.Generator, n: int) -> tuple[Any, Any]:
    """Random unit quaternions (rows whose norm is not 1 to float precision replaced by the
    identity, so they pass the upload's norm check exactly) and a field of 3 decimals within
    100,000 nT: (q (n, 4), b_nT (n, 3))."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    qn = np.sqrt(np.einsum("ij,ij->i", q, q))
    q[np.abs(qn - 1) > 4 * np.finfo(float).eps] = [1.0, 0.0, 0.0, 0.0]
    b = rng.normal(0, 2e4, (n, 3)).round(3)
    b[np.linalg.norm(b, axis=1) > 1e5] = 0.0
    return q, b


def make_telemetry(
    *,
    n: int = 20,
    start_unix: float = T0_UNIX,
    step_s: float = 10.0,
    seed: int = 0,
    modes: tuple[str, ...] = ("earth",),
    quaternions: bool = False,
    ephemeris: bool = False,
    mtq: bool = True,
    temperature: bool = False,
    decimals: int | None = 3,
) -> Telemetry:
    """A small synthetic pass: an orbit-like field (~30,000 nT, period 5,900 s) plus noise."""
    rng = np.random.default_rng(seed)
    t = start_unix + step_s * np.arange(n, dtype=np.float64)
    ph = 2 * np.pi * (t - T0_UNIX) / 5900.0
    b = np.stack(
        [22000 * np.cos(ph), 9000 * np.sin(2 * ph) + 500, 30000 * np.sin(ph)], axis=1
    ) + rng.normal(0, 10, (n, 3))
    if decimals is not None:
        b = np.round(b, decimals)
    mode = np.array([modes[(i * len(modes)) // n] for i in range(n)])
    q = None
    if quaternions:
        q = rng.normal(size=(n, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
    r = v = None
    if ephemeris:
        r = np.stack([7000 * np.cos(ph), 7000 * np.sin(ph), np.zeros(n)], axis=1)
        v = np.stack([-7.5 * np.sin(ph), 7.5 * np.cos(ph), np.zeros(n)], axis=1)
    return Telemetry(
        time_unix=t,
        b_nT=b,
        mode=mode,
        quat_wxyz=q,
        r_km=r,
        v_km_s=v,
        mtq=(rng.random(n) < 0.1) if mtq else None,
        temperature_C=np.round(20 + rng.normal(0, 1, n), 2) if temperature else None,
    )


def _columns(tm: Telemetry, time_format: str) -> dict[str, list[Any]]:
    cols: dict[str, list[Any]] = {}
    if time_format == "iso":
        cols["time"] = [str(s) for s in unix_to_iso_array(tm.time_unix)]
    else:
        cols["time"] = tm.time_unix.tolist()
    cols["bx"], cols["by"], cols["bz"] = (tm.b_nT[:, i].tolist() for i in range(3))
    cols["mode"] = [str(m) for m in tm.mode]
    if tm.quat_wxyz is not None:
        for i, c in enumerate(("qw", "qx", "qy", "qz")):
            cols[c] = tm.quat_wxyz[:, i].tolist()
    if tm.r_km is not None and tm.v_km_s is not None:
        for i, c in enumerate(("x", "y", "z")):
            cols[c] = tm.r_km[:, i].tolist()
        for i, c in enumerate(("vx", "vy", "vz")):
            cols[c] = tm.v_km_s[:, i].tolist()
    if tm.mtq is not None:
        cols["mtq"] = tm.mtq.astype(int).tolist()
    if tm.temperature_C is not None:
        cols["temperature"] = tm.temperature_C.tolist()
    return cols


def telemetry_csv(tm: Telemetry, *, time_format: str = "iso") -> bytes:
    """CSV in the pass format (floats with round-trip repr)."""
    cols = _columns(tm, time_format)
    names = list(cols)
    lines = [",".join(names)]
    for row in zip(*(cols[c] for c in names), strict=True):
        lines.append(",".join(repr(x) if isinstance(x, float) else str(x) for x in row))
    return ("\n".join(lines) + "\n").encode()


def telemetry_json(tm: Telemetry, *, time_format: str = "iso") -> bytes:
    return json.dumps(_columns(tm, time_format)).encode()


def pass_csv(**kwargs: Any) -> bytes:
    """A CSV pass (see make_telemetry for the arguments; ``time_format`` iso or unix)."""
    time_format = kwargs.pop("time_format", "iso")
    return telemetry_csv(make_telemetry(**kwargs), time_format=time_format)


def csv_rows(body: bytes) -> list[list[str]]:
    return [ln.split(",") for ln in body.decode().splitlines()]


def csv_from_rows(rows: list[list[str]]) -> bytes:
    return ("\n".join(",".join(r) for r in rows) + "\n").encode()
