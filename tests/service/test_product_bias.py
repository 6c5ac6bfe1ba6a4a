"""Per-sample bias columns of the binary products (``bias=true``): Parquet ``bias_*``,
``ob_*``, ``residual_*`` columns and CDF ``B_bias``, ``B_onboard``, ``B_residual`` variables
with their ISTP attributes, read back with pyarrow and cdflib and compared with the CSV of the
same request and with the simulated truth; the on-board bias from a pass's ``ob_*`` columns and
from a recorded uplink; ``magbias export --bias``."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import cdflib
import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from app.telemetry_io import write_pass_csv
from calib_core import Telemetry
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, make_telemetry, spacecraft_payload

API = "/api/v1"
AXES = ("x", "y", "z")
BIAS_NAMES = tuple(f"{p}_{a}" for p in ("bias", "ob", "residual") for a in AXES)
CDF_VARIABLES = {"bias": "B_bias", "ob": "B_onboard", "residual": "B_residual"}
#: the estimate: Delta(valid_to) and a drift, so the bias differs from sample to sample
BIAS_END = (1000.0, -800.0, 600.0)
DRIFT_NT_PER_H = (2.0, -1.5, 0.75)
VALID_TO = T0_UNIX + 24 * HOUR_S
#: the uplinked bias takes effect inside the second pass (which has no ob_* columns)
N, STEP_S = 400, 10.0
PASS_B_START = T0_UNIX + 6000.0
UPLINK_AT = PASS_B_START + 150 * STEP_S + 5.0
#: the CSV has 3 decimals: its values are within half a unit (and a float64 ulp) of the file's
CSV_TOLERANCE_NT = 5e-4 + 1e-9


def _with_ob(tm: Telemetry) -> Telemetry:
    n = len(tm)
    out = tm.select(slice(None))
    out.onboard_bias_nT = np.round(
        np.column_stack(
            [np.full(n, 990.5), np.linspace(-790.0, -801.0, n), 600.0 + np.sin(np.arange(n))]
        ),
        3,
    )
    return out


@pytest.fixture
def scene(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> dict[str, Any]:
    """Pass A with ``ob_*`` columns, pass B without (the uplink recorded inside it supplies the
    on-board bias from ``UPLINK_AT`` on), one accepted drifting estimate over both."""
    r = client.post(f"{API}/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201, r.text
    sc = int(r.json()["id"])
    pass_a = _with_ob(make_telemetry(n=N, step_s=STEP_S, seed=1))
    pass_b = make_telemetry(n=N, start_unix=PASS_B_START, step_s=STEP_S, seed=2)
    for tm in (pass_a, pass_b):
        r = client.post(
            f"{API}/spacecraft/{sc}/passes",
            content=write_pass_csv(tm),
            headers={**operator, "Content-Type": "text/csv"},
        )
        assert r.status_code == 201, r.text
    result = make_result(bias=BIAS_END, valid_to=VALID_TO, drift_nT_per_h=DRIFT_NT_PER_H)
    with write_session(app.state.sessionmaker) as s:
        (est,) = store(s, sc, result)
        est_id = est.id
    ap = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals", json={"estimate_id": est_id}, headers=operator
    )
    assert ap.status_code == 201, ap.text
    up = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals/{ap.json()['id']}/uplink",
        json={"effective": UPLINK_AT},
        headers=operator,
    )
    assert up.status_code == 200, up.text
    t = np.concatenate([pass_a.time_unix, pass_b.time_unix])
    assert pass_a.onboard_bias_nT is not None
    ob_b = np.where((pass_b.time_unix >= UPLINK_AT)[:, None], np.asarray(ap.json()["bias_nT"]), 0.0)
    truth_bias = np.asarray(BIAS_END) + np.outer(t - VALID_TO, DRIFT_NT_PER_H) / HOUR_S
    ob = np.concatenate([pass_a.onboard_bias_nT, ob_b])
    return {
        "sc": sc,
        "t": t,
        # the raw field: the telemetry's b plus what was subtracted on board
        "raw": np.concatenate([pass_a.b_nT, pass_b.b_nT]) + ob,
        "ob": ob,
        "bias": truth_bias,
        "uplinked": np.asarray(ap.json()["bias_nT"]),
    }


def _get(client: TestClient, sc: int, hdr: dict[str, str], fmt: str, bias: bool = True) -> Any:
    r = client.get(
        f"{API}/spacecraft/{sc}/corrected",
        params={"format": fmt, "bias": "true" if bias else "false"},
        headers=hdr,
    )
    assert r.status_code == 200, r.text
    return r


def _csv_columns(body: bytes) -> dict[str, np.ndarray]:
    """The CSV read by pyarrow's CSV reader: every value column as float64."""
    table = pacsv.read_csv(
        io.BytesIO(body), convert_options=pacsv.ConvertOptions(column_types={"time": pa.string()})
    )
    return {n: table.column(n).to_numpy() for n in table.column_names if n != "time"}


def _vectors(cols: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([cols[f"{prefix}_{a}"] for a in AXES])


def _check_against(got: dict[str, np.ndarray], csv: dict[str, np.ndarray], scene: Any) -> None:
    """The product's bias vectors against the CSV's (3 decimals) and against the truth."""
    for prefix in ("bias", "ob", "residual"):
        np.testing.assert_allclose(
            _vectors(got, prefix), _vectors(csv, prefix), rtol=0, atol=CSV_TOLERANCE_NT
        )
    # the truth: the estimate's Delta(t), the ob_* columns and the uplink, their difference
    np.testing.assert_allclose(_vectors(got, "bias"), scene["bias"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(_vectors(got, "ob"), scene["ob"])
    np.testing.assert_allclose(
        _vectors(got, "residual"), scene["bias"] - scene["ob"], rtol=0, atol=1e-9
    )
    corrected = np.column_stack([got[f"b{a}"] for a in AXES])
    np.testing.assert_allclose(corrected, scene["raw"] - scene["bias"], rtol=0, atol=1e-9)


def test_parquet_bias_columns_match_the_csv(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    csv_r = _get(client, scene["sc"], viewer, "csv")
    assert csv_r.headers["X-Magbias-Onboard-Source"] == "mixed"
    csv = _csv_columns(csv_r.content)
    r = _get(client, scene["sc"], viewer, "parquet")
    assert r.headers["X-Magbias-Onboard-Source"] == "mixed"
    table = pq.read_table(io.BytesIO(r.content))
    assert table.num_rows == scene["t"].shape[0] == csv["bx"].shape[0]
    names = table.column_names
    assert names[-9:] == list(BIAS_NAMES)  # the CSV's names, after bx, by, bz
    for n in BIAS_NAMES:
        field = table.schema.field(n)
        assert field.type == pa.float64()
        assert field.metadata[b"unit"] == b"nT" and field.metadata[b"frame"] == b"magnetometer"
    got = {n: table.column(n).to_numpy() for n in names if n not in ("time", "mode")}
    _check_against(got, csv, scene)
    # both ways of supplying ob were exercised: varying columns, zero, then the uplink
    ob = _vectors(got, "ob")
    later = scene["t"] >= UPLINK_AT
    assert np.unique(ob[: N // 2, 1]).shape[0] > 100
    assert not ob[N : N + 150].any() and np.all(ob[later] == scene["uplinked"])
    plain = pq.read_table(io.BytesIO(_get(client, scene["sc"], viewer, "parquet", False).content))
    assert not set(BIAS_NAMES) & set(plain.column_names)


def test_cdf_bias_variables_istp_and_match_the_csv(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any], tmp_path: Path
) -> None:
    csv = _csv_columns(_get(client, scene["sc"], viewer, "csv").content)
    path = tmp_path / "bias.cdf"
    path.write_bytes(_get(client, scene["sc"], viewer, "cdf").content)
    cdf = cdflib.CDF(str(path))
    got: dict[str, np.ndarray] = {}
    corr = cdf.varget("B_corrected")
    got.update({f"b{a}": corr[:, k] for k, a in enumerate(AXES)})
    for prefix, var in CDF_VARIABLES.items():
        info = cdf.varinq(var)
        assert info.Data_Type_Description == "CDF_DOUBLE" and info.Dim_Sizes == [3]
        values = cdf.varget(var)
        assert values.shape == (scene["t"].shape[0], 3)
        got.update({f"{prefix}_{a}": values[:, k] for k, a in enumerate(AXES)})
        att = cdf.varattsget(var)
        assert att["UNITS"] == "nT" and att["DEPEND_0"] == "Epoch" and att["VAR_TYPE"] == "data"
        assert att["FIELDNAM"] == var and att["CATDESC"]
        assert att["FILLVAL"] == -1e31 and att["VALIDMIN"] < -1e5 < 1e5 < att["VALIDMAX"]
        labels = cdf.varget(att["LABL_PTR_1"])
        assert [s.strip() for s in labels] == [f"B{a} {var[2:]}" for a in AXES]
        assert cdf.varattsget(att["LABL_PTR_1"])["VAR_TYPE"] == "metadata"
    assert len(cdf.varget("Epoch")) == scene["t"].shape[0]
    _check_against(got, csv, scene)
    plain = tmp_path / "plain.cdf"
    plain.write_bytes(_get(client, scene["sc"], viewer, "cdf", False).content)
    assert "B_bias" not in cdflib.CDF(str(plain)).cdf_info().zVariables


def test_export_command_bias(
    client: TestClient,
    viewer: dict[str, str],
    scene: dict[str, Any],
    db_url: str,
    tmp_path: Path,
) -> None:
    name = client.get(f"{API}/spacecraft/{scene['sc']}", headers=viewer).json()["name"]
    csv = _csv_columns(_get(client, scene["sc"], viewer, "csv").content)
    for fmt in ("csv", "parquet", "cdf"):
        out = tmp_path / f"x.{fmt}"
        cmd = [sys.executable, "-m", "app.cli", "export", "--spacecraft", name, "--bias"]
        p = subprocess.run(
            [*cmd, "--format", fmt, "--out", str(out)],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
            env={**os.environ, "MAGBIAS_DATABASE_URL": db_url},
        )
        assert p.returncode == 0, p.stderr
        if fmt == "csv":
            got = _csv_columns(out.read_bytes())
            assert got.keys() == csv.keys()
            for k, v in csv.items():  # the same request as over HTTP: the same text
                np.testing.assert_array_equal(got[k], v)
        elif fmt == "parquet":
            table = pq.read_table(out)
            got = {n: table.column(n).to_numpy() for n in table.column_names[2:]}
            _check_against(got, csv, scene)
        else:
            cdf = cdflib.CDF(str(out))
            got = {f"b{a}": cdf.varget("B_corrected")[:, k] for k, a in enumerate(AXES)}
            for prefix, var in CDF_VARIABLES.items():
                got.update({f"{prefix}_{a}": cdf.varget(var)[:, k] for k, a in enumerate(AXES)})
            _check_against(got, csv, scene)
