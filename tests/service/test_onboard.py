"""The bias subtracted on board (``ob_x, ob_y, ob_z``): parsed in every pass format, stored by
the codec (version 2; version-1 blobs still load), estimation on the raw field b + ob, and an
uplink simulated end to end in both ways (``ob_*`` columns, recorded uplinks): the estimate is
continuous across the uplink and the residual after it is near zero."""

from __future__ import annotations

import csv
import io
import struct
from functools import lru_cache
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.jobs.worker import Worker
from app.settings import Settings
from app.storage.codec import decode_telemetry, encode_telemetry
from app.telemetry_io import PassValidationError, parse_pass, write_pass_csv
from calib_core import (
    EstimationConfig,
    Simulation,
    SimulationSpec,
    Telemetry,
    estimate,
    schedule_for,
    simulate,
)
from tests.helpers.factories import make_telemetry, spacecraft_payload
from tests.helpers.sim_cases import BIAS, START

API = "/api/v1"
CSV = {"Content-Type": "text/csv"}
HALF_S = 8 * 3600.0
T_UPLINK = START + HALF_S
IGRF = {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}
#: orbit_geometry with the IGRF mean on 8 h of Earth pointing at 30 s: within this of the truth
TRUTH_TOLERANCE_NT = 15.0


def _with_ob(n: int = 50) -> Telemetry:
    tm = make_telemetry(n=n)
    ob = np.column_stack([np.full(n, 12.5), np.linspace(-3.0, 3.0, n), np.full(n, 0.125)])
    out = tm.select(slice(None))
    out.onboard_bias_nT = ob
    return out


def _columns(tm: Telemetry) -> dict[str, Any]:
    doc = {"time": tm.time_unix, "bx": tm.b_nT[:, 0], "by": tm.b_nT[:, 1], "bz": tm.b_nT[:, 2]}
    assert tm.onboard_bias_nT is not None
    doc.update({c: tm.onboard_bias_nT[:, j] for j, c in enumerate(("ob_x", "ob_y", "ob_z"))})
    return doc


@pytest.mark.parametrize("fmt", ["csv", "json", "npz", "parquet"])
def test_every_format_reads_the_onboard_columns(fmt: str) -> None:
    tm = _with_ob()
    cols = _columns(tm)
    if fmt == "csv":
        body, ctype = write_pass_csv(tm, time_format="unix"), "text/csv"
    elif fmt == "json":
        import json

        doc = {k: v.tolist() for k, v in cols.items()} | {"mode": tm.mode.tolist()}
        body, ctype = json.dumps(doc).encode(), "application/json"
    elif fmt == "npz":
        buf = io.BytesIO()
        np.savez(buf, mode=tm.mode, **cols)
        body, ctype = buf.getvalue(), "application/x-npz"
    else:
        buf = io.BytesIO()
        pq.write_table(pa.table({**cols, "mode": tm.mode.tolist()}), buf)
        body, ctype = buf.getvalue(), "application/vnd.apache.parquet"
    got = parse_pass(body, ctype)
    assert got.onboard_bias_nT is not None
    assert np.array_equal(got.onboard_bias_nT, tm.onboard_bias_nT)
    assert np.array_equal(got.b_nT, tm.b_nT)
    assert np.array_equal(got.raw().b_nT, tm.b_nT + tm.onboard_bias_nT)


def test_onboard_columns_all_three_or_none() -> None:
    rows = list(csv.reader(io.StringIO(write_pass_csv(_with_ob(3)).decode())))
    keep = [i for i, c in enumerate(rows[0]) if c != "ob_y"]
    body = "\n".join(",".join(r[i] for i in keep) for r in rows).encode()
    with pytest.raises(PassValidationError) as exc:
        parse_pass(body, "text/csv")
    assert exc.value.column == "ob_y"
    assert "onboard bias columns must be given all 3 or none" in str(exc.value)


def test_codec_stores_ob_and_still_reads_version_1() -> None:
    tm = _with_ob(200)
    blob = encode_telemetry(tm)
    assert blob[4] == 2
    assert decode_telemetry(blob).equals(tm)
    plain = make_telemetry(n=200)
    v1 = bytearray(encode_telemetry(plain))
    v1[4] = 1  # the same layout, without ob_* columns, was version 1
    assert decode_telemetry(bytes(v1)).equals(plain)
    bad = bytearray(blob)
    bad[4] = 1
    with pytest.raises(ValueError, match="'ob_x' in a version 1 blob"):
        decode_telemetry(bytes(bad))
    assert struct.unpack_from("<B", blob, 4) == (2,)


@lru_cache(maxsize=4)
def _sim(hours: float, onboard: tuple[float, float, float] | None, columns: bool) -> Simulation:
    return simulate(
        SimulationSpec(
            start_unix=START,
            hours=hours,
            step_s=30.0,
            bias_nT=BIAS,
            schedule=schedule_for("earth"),
            onboard_bias_nT=onboard,
            onboard_from_unix=T_UPLINK,
            onboard_columns=columns,
        )
    )


def test_simulated_onboard_subtraction_and_estimation_on_the_raw_field() -> None:
    ob = (990.0, -795.5, 604.25)
    plain, sub = _sim(16.0, None, True), _sim(16.0, ob, True)
    after = sub.telemetry.time_unix >= T_UPLINK
    assert sub.telemetry.onboard_bias_nT is not None
    assert np.array_equal(sub.telemetry.onboard_bias_nT[after], np.tile(ob, (int(after.sum()), 1)))
    assert not sub.telemetry.onboard_bias_nT[~after].any()
    # same seed: b + ob is the unsubtracted measurement to the telemetry's 1e-3 nT rounding
    assert np.max(np.abs(sub.telemetry.raw().b_nT - plain.telemetry.b_nT)) <= 1.0e-3 + 1e-9
    cfg = EstimationConfig().with_method("orbit_geometry")
    r_sub = estimate(sub.telemetry, [sub.tle], cfg)
    r_plain = estimate(plain.telemetry, [plain.tle], cfg)
    assert np.max(np.abs(r_sub.bias_nT - r_plain.bias_nT)) < 0.01  # rounding only
    stripped = sub.telemetry.select(slice(None))
    stripped.onboard_bias_nT = None  # b alone: the estimate would miss ob after the uplink
    r_b = estimate(stripped, [sub.tle], cfg)
    assert np.max(np.abs(r_b.bias_nT - r_sub.bias_nT)) > 100.0


def _run_jobs(app: FastAPI, settings: Settings) -> None:
    w = Worker(app.state.sessionmaker, settings.model_copy(update={"job_retry_base_s": 0.0}))
    while w.run_once():
        pass


def _upload(client: TestClient, sc: int, tm: Telemetry, operator: dict[str, str]) -> None:
    r = client.post(
        f"{API}/spacecraft/{sc}/passes", content=write_pass_csv(tm), headers={**operator, **CSV}
    )
    assert r.status_code == 201, r.text


def _estimation(
    client: TestClient, app: FastAPI, settings: Settings, sc: int, t0: float, t1: float, hdr: Any
) -> dict[str, Any]:
    r = client.post(
        f"{API}/spacecraft/{sc}/estimations",
        json={"method": "orbit_geometry", "from": t0, "to": t1, "config": IGRF},
        headers=hdr,
    )
    assert r.status_code == 202, r.text
    _run_jobs(app, settings)
    job = client.get(f"{API}/jobs/{r.json()['job_id']}", headers=hdr).json()
    assert job["status"] == "succeeded", job
    return dict(job["result"])


def _corrected(client: TestClient, sc: int, t0: float, t1: float, hdr: Any) -> Any:
    r = client.get(
        f"{API}/spacecraft/{sc}/corrected",
        params={"from": t0, "to": t1, "format": "json", "bias": "true"},
        headers=hdr,
    )
    assert r.status_code == 200, r.text
    return r


@pytest.mark.parametrize("way", ["columns", "uplinks"])
def test_estimate_continuous_and_residual_zero_across_an_uplink(
    way: str,
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
) -> None:
    first = _sim(HALF_S / 3600.0, None, True)
    tle = [first.tle.line1, first.tle.line2]
    r = client.post(f"{API}/spacecraft", json=spacecraft_payload(tle=tle), headers=admin)
    sc = int(r.json()["id"])
    _upload(client, sc, first.telemetry, operator)
    before = _estimation(client, app, settings, sc, START, T_UPLINK - 1, operator)
    assert before["onboard_source"] == "uplinks"  # no ob_* columns: the (no) uplinks apply
    b1 = np.array(before["bias_nT"])
    ap = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals",
        json={"estimate_id": before["estimate_id"]},
        headers=operator,
    ).json()
    up = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals/{ap['id']}/uplink",
        json={"effective": T_UPLINK},
        headers=operator,
    )
    assert up.status_code == 200, up.text

    # the spacecraft subtracts the approved bias on board from T_UPLINK on
    full = _sim(2 * HALF_S / 3600.0, tuple(ap["bias_nT"]), way == "columns")
    tm = full.telemetry
    _upload(client, sc, tm.select(tm.time_unix >= T_UPLINK), operator)
    after = _estimation(client, app, settings, sc, T_UPLINK, START + 2 * HALF_S, operator)
    assert after["onboard_source"] == ("telemetry" if way == "columns" else "uplinks")
    b2 = np.array(after["bias_nT"])
    # continuous: both are of the total bias (measured: within 4 nT of each other, while
    # the uplink moved the telemetry's field by ~1000 nT), and of the truth
    assert np.all(np.abs(b2 - b1) <= TRUTH_TOLERANCE_NT)
    assert np.all(np.abs(b2 - np.array(BIAS)) <= TRUTH_TOLERANCE_NT)

    resp = _corrected(client, sc, T_UPLINK, START + 2 * HALF_S, operator)
    assert resp.headers["X-Magbias-Onboard-Source"] == after["onboard_source"]
    doc = resp.json()
    ob = np.column_stack([doc[f"ob_{a}"] for a in "xyz"])
    total = np.column_stack([doc[f"bias_{a}"] for a in "xyz"])
    residual = np.column_stack([doc[f"residual_{a}"] for a in "xyz"])
    assert np.allclose(ob, np.round(ap["bias_nT"], 3), atol=1e-9)
    assert np.allclose(total, np.round(b2, 3), atol=1e-9)  # the newest estimate applies
    assert np.allclose(residual, total - ob, atol=2e-3)
    assert np.max(np.abs(residual)) <= TRUTH_TOLERANCE_NT  # near zero after the uplink
    # corrected = raw - total = b - residual: the onboard bias is not removed twice
    b = tm.b_nT[tm.time_unix >= T_UPLINK]
    corr = np.column_stack([doc[k] for k in ("bx", "by", "bz")])
    assert np.allclose(corr, b - (b2 - np.array(ap["bias_nT"])), atol=2e-3)

    pre = _corrected(client, sc, START, T_UPLINK - 1, operator).json()
    assert not np.any([pre[f"ob_{a}"] for a in "xyz"])  # nothing on board before the uplink

    ap2 = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals",
        json={"estimate_id": after["estimate_id"]},
        headers=operator,
    ).json()
    u = client.get(
        f"{API}/spacecraft/{sc}/bias/uplink", params={"approval_id": ap2["id"]}, headers=operator
    ).json()
    assert u["onboard_before_nT"] == pytest.approx(ap["bias_nT"], abs=1e-9)
    kind = "telemetry" if way == "columns" else "uplinks"
    assert u["onboard_source"]["kind"] == kind
    assert np.max(np.abs(np.array(u["residual_nT"]))) <= TRUTH_TOLERANCE_NT
