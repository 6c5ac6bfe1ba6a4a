"""Parquet and CDF products: read back with pyarrow and cdflib, times against erfa's leap
seconds, ISTP attributes, the applied estimates named, bounded memory, ``magbias export``."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import tracemalloc
from pathlib import Path
from typing import Any

import cdflib
import erfa
import numpy as np
import pyarrow.parquet as pq
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from app.products.cdf import unix_to_tt2000, write_cdf
from app.products.common import product_chunks
from app.products.http import meta_for
from app.products.parquet import write_parquet
from app.services import corrected as corr
from app.services import passes as pass_svc
from app.storage.codec import content_hash, encode_telemetry
from calib_core import Telemetry
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import T0_UNIX, make_telemetry
from tests.service import test_bias_corrected as bc

scene = bc.scene  # the fixture: two passes, five estimates
_sc, reference_delta = bc._sc, bc.reference_delta


def erfa_tt2000_ns(t_unix: np.ndarray) -> np.ndarray:
    """TT2000 from erfa's own leap second table: calendar UTC -> TAI -> TT (``dtf2d`` builds
    the UTC quasi-JD, whose day has 86,401 s before a leap second), ns since J2000 TT."""
    whole = np.floor(t_unix)
    cal = whole.astype("datetime64[s]")
    days = cal.astype("datetime64[D]")
    ymd = days.astype(object)
    sec_of_day = (cal - days).astype(np.int64)
    utc1, utc2 = erfa.dtf2d(
        "UTC",
        np.array([d.year for d in ymd]),
        np.array([d.month for d in ymd]),
        np.array([d.day for d in ymd]),
        sec_of_day // 3600,
        (sec_of_day // 60) % 60,
        (sec_of_day % 60) + (t_unix - whole),
    )
    tai1, tai2 = erfa.utctai(utc1, utc2)
    tt1, tt2 = erfa.taitt(tai1, tai2)
    return ((tt1 - 2451545.0) + tt2) * 86400e9


def test_tt2000_leap_seconds_against_erfa() -> None:
    rng = np.random.default_rng(3)
    t = rng.uniform(63072000.0, 1.8e9, 20_000)  # 1972 .. 2027 (erfa's table ends)
    # every leap second, a millisecond before and after
    import datetime as dt

    from cdflib import cdfepoch

    edges = [
        dt.datetime(int(y), int(m), int(d), tzinfo=dt.UTC).timestamp()
        for y, m, d, _, d1, _ in cdfepoch.LTS
        if y >= 1972 and d1 == 0.0
    ]
    t = np.concatenate([t, np.array(edges[1:]) - 1e-3, np.array(edges) + 1e-3])
    diff_ns = unix_to_tt2000(t).astype(np.float64) - erfa_tt2000_ns(t)
    assert np.max(np.abs(diff_ns)) < 2_000.0  # ns: float64 day fractions in erfa's answer
    # across 2016-12-31 the Unix clock advances 2 ms, the TT2000 clock 1.002 s
    a, b = unix_to_tt2000(np.array([1483228799.999, 1483228800.001]))
    assert b - a == 1_002_000_000


def _expected(scene: dict[str, Any]) -> tuple[Telemetry, np.ndarray, list[int]]:
    tm: Telemetry = scene["tm"]
    delta, used, _ = reference_delta(tm.time_unix, tm.mode, scene["accepted"])
    return tm, tm.b_nT - delta, sorted(set().union(*used))


def test_parquet_over_http(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    tm, expected, applied = _expected(scene)
    url = f"/api/v1/spacecraft/{scene['sc']}/corrected"
    r = client.get(url, params={"format": "parquet"}, headers=viewer)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/vnd.apache.parquet"
    table = pq.read_table(io.BytesIO(r.content))
    assert table.num_rows == tm.time_unix.shape[0]
    t_ns = table.column("time").cast("int64").to_numpy()
    np.testing.assert_allclose(t_ns / 1e9, tm.time_unix, rtol=0, atol=1e-6)
    for k, a in enumerate("xyz"):
        np.testing.assert_array_equal(table.column(f"b{a}_raw").to_numpy(), tm.b_nT[:, k])
        np.testing.assert_allclose(table.column(f"b{a}").to_numpy(), expected[:, k], atol=1e-9)
    assert table.column("mode").to_pylist() == tm.mode.tolist()
    doc = json.loads(table.schema.metadata[b"magbias"])
    assert [e["id"] for e in doc["estimates"]] == applied
    assert {e["method"] for e in doc["estimates"]} == {"orbit_geometry"}
    assert table.schema.field("bx").metadata[b"unit"] == b"nT"


def test_cdf_over_http_istp(
    client: TestClient,
    viewer: dict[str, str],
    scene: dict[str, Any],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    tm, expected, applied = _expected(scene)
    url = f"/api/v1/spacecraft/{scene['sc']}/corrected"
    r = client.get(url, params={"format": "cdf"}, headers=viewer)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/x-cdf"
    path = tmp_path / "p.cdf"
    path.write_bytes(r.content)
    cdf = cdflib.CDF(str(path))
    epoch = cdf.varget("Epoch")
    assert cdf.varinq("Epoch").Data_Type_Description == "CDF_TIME_TT2000"
    np.testing.assert_allclose(epoch.astype(float), erfa_tt2000_ns(tm.time_unix), atol=2_000)
    np.testing.assert_array_equal(cdf.varget("B_raw"), tm.b_nT)
    np.testing.assert_allclose(cdf.varget("B_corrected"), expected, atol=1e-9)
    for name in ("B_raw", "B_corrected"):
        att = cdf.varattsget(name)
        assert att["UNITS"] == "nT" and att["DEPEND_0"] == "Epoch" and att["VAR_TYPE"] == "data"
        assert att["FILLVAL"] == -1e31 and att["VALIDMIN"] < -1e5 < 1e5 < att["VALIDMAX"]
        labels = cdf.varget(att["LABL_PTR_1"])
        assert [s.strip() for s in labels] == [f"B{a} {name[2:]}" for a in "xyz"]
        assert cdf.varattsget(att["LABL_PTR_1"])["VAR_TYPE"] == "metadata"
    ep = cdf.varattsget("Epoch")
    assert ep["VAR_TYPE"] == "support_data" and ep["FILLVAL"] == -9223372036854775808
    assert cdf.varattsget("B_corrected")["magbias_applied_ids"] == " ".join(map(str, applied))
    # the variable attribute is written (a name repeating a global one would be skipped)
    terms = "; ".join(f"{i}: bias" for i in applied)
    assert cdf.varattsget("B_corrected")["magbias_terms_applied"] == terms
    assert "already defined" not in capsys.readouterr().out  # cdflib's note of a skipped name
    g = cdf.globalattsget()
    assert g["magbias_estimate_ids"] == [str(i) for i in applied]
    assert g["magbias_methods"] == ["orbit_geometry"]
    assert len(g["magbias_validity"]) == len(applied)
    name = client.get(f"/api/v1/spacecraft/{scene['sc']}", headers=viewer).json()["name"]
    assert g["Logical_source"] == [f"{name.lower()}_l2_mag"] and g["Project"] == ["magbias"]


def _peaks(app: FastAPI, sc: int, tmp_path: Path) -> dict[str, int]:
    with write_session(app.state.sessionmaker) as s:
        plan = corr.plan_correction(s, sc, None, None)
        meta = meta_for(s, plan)
    out = {}
    writers = {"parquet": write_parquet, "cdf": write_cdf}
    for name, bias in ((f, b) for f in writers for b in (False, True)):
        key = f"{name}{'+bias' if bias else ''}"
        tracemalloc.start()
        try:
            n = writers[name](
                tmp_path / f"{sc}{'_bias' if bias else ''}.{name}",
                product_chunks(app.state.sessionmaker, plan),
                meta,
                bias=bias,
            )
            _, out[key] = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
        assert n > 0
    return out


def test_product_memory_does_not_grow_with_the_span(
    client: TestClient, app: FastAPI, admin: dict[str, str], tmp_path: Path
) -> None:
    """Peak traced memory writing 2 vs 8 passes of 200,000 samples, without and with the
    per-sample bias columns."""
    few, many = _sc(client, admin), _sc(client, admin)
    n, step = 200_000, 0.1
    for sc, count in ((few, 2), (many, 8)):
        for k in range(count):
            tm = make_telemetry(n=n, start_unix=T0_UNIX + k * n * step * 1.5, step_s=step, seed=k)
            prepared = pass_svc.PreparedPass(tm, encode_telemetry(tm), content_hash(tm))
            pass_svc.store_pass(app.state.sessionmaker, sc, prepared)
        with write_session(app.state.sessionmaker) as s:
            store(s, sc, make_result(valid_from=T0_UNIX, valid_to=T0_UNIX + 3600))
    p_few, p_many = _peaks(app, few, tmp_path), _peaks(app, many, tmp_path)
    for fmt in p_few:
        # 4x the span: memory held per span would be >= 3x; the read-ahead thread's timing
        # moves the peak by up to ~1.4x (one or two decoded passes at once)
        assert p_many[fmt] < 1.6 * p_few[fmt], (fmt, p_few, p_many)
        # less than the span's columns (7 float64, 16 with the bias): never held whole
        assert p_many[fmt] < 8 * n * (16 if "bias" in fmt else 7) * 8, (fmt, p_many)
    assert len(cdflib.CDF(str(tmp_path / f"{many}.cdf")).varget("Epoch")) == 8 * n
    with_bias = cdflib.CDF(str(tmp_path / f"{many}_bias.cdf"))
    assert with_bias.varget("B_residual", startrec=0, endrec=9).shape == (10, 3)


@pytest.mark.parametrize("fmt", ["csv", "json", "parquet", "cdf"])
def test_export_command(
    client: TestClient,
    viewer: dict[str, str],
    scene: dict[str, Any],
    db_url: str,
    tmp_path: Path,
    fmt: str,
) -> None:
    tm, expected, _ = _expected(scene)
    name = client.get(f"/api/v1/spacecraft/{scene['sc']}", headers=viewer).json()["name"]
    out = tmp_path / f"x.{fmt}"
    mid = (tm.time_unix[0] + tm.time_unix[-1]) / 2
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "export",
            "--spacecraft",
            name,
            "--from",
            str(mid),
            "--format",
            fmt,
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env={**os.environ, "MAGBIAS_DATABASE_URL": db_url},
    )
    assert p.returncode == 0, p.stderr
    keep = tm.time_unix >= mid
    if fmt == "parquet":
        got = pq.read_table(out).column("bz").to_numpy()
    elif fmt == "cdf":
        got = cdflib.CDF(str(out)).varget("B_corrected")[:, 2]
    elif fmt == "json":
        got = np.array(json.loads(out.read_text())["bz"])
    else:
        got = np.loadtxt(out, delimiter=",", skiprows=1, usecols=3)
    np.testing.assert_allclose(got, expected[keep, 2], atol=5e-4)
    assert json.loads(p.stdout.strip().splitlines()[-1])["format"] == fmt
