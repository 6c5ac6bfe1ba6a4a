"""Corrected samples: raw - Delta(t) exactly, with the estimate of each sample and axis chosen
by the rules of app.services.corrected (checked against a per-sample reference written from
the rules), the applied ids and uncorrected intervals named before streaming, range clipping,
both formats, and memory that does not grow with the number of passes."""

from __future__ import annotations

import tracemalloc
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from app.db.session import write_session
from app.services import corrected as corr
from app.services import corrected_formats as corr_fmt
from app.services import passes as pass_svc
from app.storage.codec import content_hash, encode_telemetry
from app.telemetry_io import iter_samples_csv
from calib_core import EstimateResult, Telemetry, unix_to_iso, unix_to_iso_array
from tests.helpers.estimates import HOUR_S, make_result, store
from tests.helpers.factories import T0_UNIX, make_telemetry, spacecraft_payload, telemetry_csv

CSV = {"Content-Type": "text/csv"}
AXES = "xyz"


def _sc(client: TestClient, admin: dict[str, str]) -> int:
    r = client.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _upload(client: TestClient, operator: dict[str, str], sc: int, tm: Telemetry) -> None:
    r = client.post(
        f"/api/v1/spacecraft/{sc}/passes", content=telemetry_csv(tm), headers={**operator, **CSV}
    )
    assert r.status_code == 201, r.text


# -- the reference: the selection rules applied sample by sample ---------------------------


def _valid_for(e: EstimateResult, mode: str, axis: int) -> bool:
    if e.valid_axes[axis]:
        return True
    return bool(e.per_mode and mode in e.per_mode and e.per_mode[mode].valid_axes[axis])


def reference_delta(
    t: np.ndarray, mode: np.ndarray, accepted: list[tuple[int, EstimateResult]]
) -> tuple[np.ndarray, list[set[int]], np.ndarray]:
    """Delta per sample (N, 3), the estimate ids used per axis, and a (N, 3) mask of samples
    left uncorrected. ``accepted``: (id, result) of the accepted estimates."""
    n = t.shape[0]
    delta = np.zeros((n, 3))
    used: list[set[int]] = [set(), set(), set()]
    none = np.zeros((n, 3), dtype=bool)

    def key(item: tuple[int, EstimateResult]) -> tuple[float, int]:
        return (item[1].epoch_unix, item[0])

    for i in range(n):
        for a in range(3):
            elig = [x for x in accepted if _valid_for(x[1], str(mode[i]), a)]
            cover = [x for x in elig if x[1].valid_from_unix <= t[i] <= x[1].valid_to_unix]
            if cover:
                eid, e = max(cover, key=key)
                delta[i, a] = e.correction_nT(t[i : i + 1], mode[i : i + 1])[0, a]
            else:
                before = [x for x in elig if x[1].valid_to_unix < t[i]]
                if not before:
                    none[i, a] = True
                    continue
                eid, e = max(before, key=key)
                delta[i, a] = e.correction_nT(np.array([e.epoch_unix]), mode[i : i + 1])[0, a]
            used[a].add(eid)
    return delta, used, none


@pytest.fixture
def scene(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> dict[str, Any]:
    """Two passes (earth then sun halves) over T0-1h .. T0+7h and five estimates."""
    sc = _sc(client, admin)
    p1 = make_telemetry(n=1620, start_unix=T0_UNIX - HOUR_S, step_s=10.0, modes=("earth", "sun"))
    p2 = make_telemetry(
        n=1224, start_unix=T0_UNIX + 3.6 * HOUR_S, step_s=10.0, modes=("sun", "earth"), seed=1
    )
    for p in (p1, p2):
        _upload(client, operator, sc, p)
    h = HOUR_S
    results = [
        # drifting, x and y
        make_result(
            bias=(1000, -800, 600),
            valid=(1, 1, 0),
            valid_from=T0_UNIX,
            valid_to=T0_UNIX + 2 * h,
            drift_nT_per_h=(3.0, -2.0, 1.0),
        ),
        # newer, x and z, constant
        make_result(
            bias=(1010, -810, 610),
            valid=(1, 0, 1),
            valid_from=T0_UNIX + h,
            valid_to=T0_UNIX + 3 * h,
        ),
        # per mode: y from the common bias, every axis in sun mode
        make_result(
            bias=(1100, -700, 700),
            valid=(0, 1, 0),
            valid_from=T0_UNIX + 4 * h,
            valid_to=T0_UNIX + 5 * h,
            per_mode={"sun": {"bias": (1200, -600, 800), "valid": (1, 1, 1)}},
        ),
        # not accepted: never applied
        make_result(
            bias=(1, 2, 3), valid=(0, 0, 0), valid_from=T0_UNIX - h, valid_to=T0_UNIX + 8 * h
        ),
        make_result(
            bias=(1300, -900, 650),
            valid=(1, 1, 1),
            valid_from=T0_UNIX + 6 * h,
            valid_to=T0_UNIX + 6.5 * h,
        ),
    ]
    with write_session(app.state.sessionmaker) as s:
        rows = store(s, sc, *results)
    ids = [r.id for r in rows]
    accepted = [(i, r) for i, r, row in zip(ids, results, rows, strict=True) if row.accepted]
    assert len(accepted) == 4
    tm = Telemetry.concatenate([p1, p2])
    return {"sc": sc, "tm": tm, "passes": (p1, p2), "ids": ids, "accepted": accepted}


def inside(u: dict[str, Any], t: float) -> bool:
    lo, hi = u["from_unix"], u["to_unix"]
    return (lo < t or (u["from_inclusive"] and lo == t)) and (
        t < hi or (u["to_inclusive"] and hi == t)
    )


def test_plan_applies_the_rules_exactly(app: FastAPI, scene: dict[str, Any]) -> None:
    tm: Telemetry = scene["tm"]
    delta, used, none = reference_delta(tm.time_unix, tm.mode, scene["accepted"])
    with write_session(app.state.sessionmaker) as s:
        plan = corr.plan_correction(s, scene["sc"], None, None)
    got = plan.correct(tm.time_unix, tm.b_nT, tm.mode)
    assert np.array_equal(got, tm.b_nT - delta)  # bit for bit
    ids = scene["ids"]
    assert plan.applied_ids == sorted(set().union(*used)) == sorted(ids[:3] + ids[4:])
    # each estimate where the rules put it: E1 drifting on y up to its end, E2 constant after
    t = tm.time_unix
    i = int(np.searchsorted(t, T0_UNIX + 1.5 * HOUR_S))
    e1 = scene["accepted"][0][1]
    assert delta[i, 1] == e1.correction_nT(t[i : i + 1])[0, 1] != e1.bias_nT[1]
    j = int(np.searchsorted(t, T0_UNIX + 3.25 * HOUR_S))
    assert delta[j, 0] == 1010 and delta[j, 2] == 610  # after E2's range: its bias_nT
    # the uncorrected intervals reported cover exactly the uncorrected samples
    for a in range(3):
        for k in range(t.shape[0]):
            reported = any(
                u["axis"] == AXES[a] and u["mode"] in (None, str(tm.mode[k])) and inside(u, t[k])
                for u in plan.uncorrected
            )
            assert reported == bool(none[k, a]), (AXES[a], unix_to_iso(t[k]))
    assert none[:, 2].sum() > none[:, 0].sum() > 0  # z has no estimate before T0+1h


def test_corrected_csv_and_json_over_http(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    tm: Telemetry = scene["tm"]
    delta, used, _none = reference_delta(tm.time_unix, tm.mode, scene["accepted"])
    expected = tm.b_nT - delta
    url = f"/api/v1/spacecraft/{scene['sc']}/corrected"
    r = client.get(url, headers=viewer)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv")
    assert r.content == b"".join(iter_samples_csv(tm.time_unix, expected))
    applied = sorted(set().union(*used))
    assert r.headers["X-Magbias-Estimate-Ids"] == ",".join(map(str, applied))
    unc = r.headers["X-Magbias-Uncorrected"]
    assert f"earth:z [{unix_to_iso(T0_UNIX - HOUR_S)}, {unix_to_iso(T0_UNIX + HOUR_S)})" in unc

    j = client.get(url, params={"format": "json"}, headers=viewer)
    assert j.status_code == 200 and j.headers["content-type"].startswith("application/json")
    doc = j.json()
    assert doc["estimate_ids"] == applied and doc["frame"] == "magnetometer"
    assert doc["time"] == unix_to_iso_array(tm.time_unix).tolist()
    for a, name in enumerate(("bx", "by", "bz")):
        assert doc[name] == [float(format(v, ".3f")) for v in expected[:, a]]
    assert {(u["mode"], u["axis"]) for u in doc["uncorrected"]} >= {("earth", "z")}


def test_range_clips_samples_and_ids(
    client: TestClient, viewer: dict[str, str], scene: dict[str, Any]
) -> None:
    tm: Telemetry = scene["tm"]
    lo, hi = T0_UNIX + HOUR_S, T0_UNIX + 2 * HOUR_S
    sel = (tm.time_unix >= lo) & (tm.time_unix <= hi)
    sub = tm.select(sel)
    delta, used, none = reference_delta(sub.time_unix, sub.mode, scene["accepted"])
    assert not none.any()
    r = client.get(
        f"/api/v1/spacecraft/{scene['sc']}/corrected",
        params={"from": unix_to_iso(lo), "to": str(hi)},
        headers=viewer,
    )
    assert r.status_code == 200
    assert r.content == b"".join(iter_samples_csv(sub.time_unix, sub.b_nT - delta))
    ids = scene["ids"]
    assert r.headers["X-Magbias-Estimate-Ids"] == f"{ids[0]},{ids[1]}"
    assert r.headers["X-Magbias-Uncorrected"] == "none"
    assert sorted(set().union(*used)) == [ids[0], ids[1]]


def test_without_estimates_nothing_is_corrected(
    client: TestClient, admin: dict[str, str], operator: dict[str, str], viewer: dict[str, str]
) -> None:
    sc = _sc(client, admin)
    tm = make_telemetry(n=50)
    _upload(client, operator, sc, tm)
    r = client.get(f"/api/v1/spacecraft/{sc}/corrected", headers=viewer)
    assert r.status_code == 200
    assert r.headers["X-Magbias-Estimate-Ids"] == "none"
    span = f"[{unix_to_iso(tm.time_unix[0])}, {unix_to_iso(tm.time_unix[-1])}]"
    assert r.headers["X-Magbias-Uncorrected"] == f"x {span}; y {span}; z {span}"
    assert r.content == b"".join(iter_samples_csv(tm.time_unix, tm.b_nT))
    empty = client.get(
        f"/api/v1/spacecraft/{sc}/corrected", params={"from": "2030-01-01"}, headers=viewer
    )
    assert empty.status_code == 200 and empty.text == "time,bx,by,bz\n"
    assert (
        client.get(
            f"/api/v1/spacecraft/{sc}/corrected",
            params={"from": "2030-01-01", "format": "json"},
            headers=viewer,
        ).json()["time"]
        == []
    )
    assert (
        client.get(
            f"/api/v1/spacecraft/{sc}/corrected", params={"to": "x"}, headers=viewer
        ).status_code
        == 422
    )
    assert client.get("/api/v1/spacecraft/999/corrected", headers=viewer).status_code == 404


def _stream_peak(app: FastAPI, sc: int) -> tuple[int, int]:
    """(peak traced bytes while streaming the CSV, bytes streamed)."""
    with write_session(app.state.sessionmaker) as s:
        plan = corr.plan_correction(s, sc, None, None)
    tracemalloc.start()
    try:
        n = 0
        for chunk in corr_fmt.iter_corrected_csv(app.state.sessionmaker, plan):
            n += len(chunk)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    return int(peak), n


def test_streaming_memory_does_not_grow_with_the_data(
    client: TestClient, app: FastAPI, admin: dict[str, str]
) -> None:
    """Peak memory while streaming 2 passes vs 8 passes of 100,000 samples: the same (within
    25 %), and well under the size of the response (which is never held whole)."""
    few, many = _sc(client, admin), _sc(client, admin)
    n, step = 100_000, 0.1
    for sc, count in ((few, 2), (many, 8)):
        for k in range(count):
            tm = make_telemetry(n=n, start_unix=T0_UNIX + k * n * step * 1.5, step_s=step, seed=k)
            prepared = pass_svc.PreparedPass(tm, encode_telemetry(tm), content_hash(tm))
            pass_svc.store_pass(app.state.sessionmaker, sc, prepared)
        with write_session(app.state.sessionmaker) as s:
            store(s, sc, make_result(valid_from=T0_UNIX, valid_to=T0_UNIX + 3600))
    peak_few, _ = _stream_peak(app, few)
    peak_many, streamed = _stream_peak(app, many)
    assert streamed > 8 * n * 50  # ~55 bytes a row
    assert peak_many < 1.25 * peak_few
    assert peak_many < 0.5 * streamed
