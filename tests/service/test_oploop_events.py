"""Events and webhooks beyond the happy path: the SSE stream of a key limited to spacecraft,
a spacecraft's ``estimation.webhook_events``, ``DELETE /webhooks/{id}``, the
``approval.created`` and ``uplink.recorded`` payloads, and the audit entry that
``magbias apikey create`` writes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx
from fastapi import FastAPI
from fastapi.testclient import TestClient
from httpx_sse import connect_sse
from sqlalchemy import select

from app.db.jobs_models import Job
from app.db.oploop_models import Event
from app.db.session import make_engine, make_sessionmaker, write_session
from app.jobs.worker import Worker
from app.services import webhooks as wh_svc
from app.settings import Settings
from tests.helpers.api import problem_of
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload
from tests.helpers.servers import LiveServer
from tests.service.test_webhooks import FAST, Receiver

API = "/api/v1"


def _sc(client: TestClient, admin: dict[str, str], **config: Any) -> tuple[int, str]:
    body = spacecraft_payload(config=config or None)
    r = client.post(API + "/spacecraft", json=body, headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"]), str(body["name"])


def _hook(client: TestClient, admin: dict[str, str], url: str, events: list[str]) -> int:
    r = client.post(API + "/webhooks", json={"url": url, "events": events}, headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _webhook_jobs(app: FastAPI) -> list[Job]:
    with app.state.sessionmaker() as s:
        return list(s.execute(select(Job).where(Job.kind == "webhook").order_by(Job.id)).scalars())


def test_sse_of_a_limited_key_carries_only_its_spacecraft(server: LiveServer, db_url: str) -> None:
    h = server.headers()
    names = [f"SSE-OWN-{server.base_url[-5:]}", f"SSE-OTHER-{server.base_url[-5:]}"]
    ids = [
        httpx.post(
            server.base_url + API + "/spacecraft", json=spacecraft_payload(name=n), headers=h
        ).json()["id"]
        for n in names
    ]
    key = httpx.post(
        server.base_url + API + "/keys",
        json={"name": "sse-limited", "role": "viewer", "spacecraft": names[:1]},
        headers=h,
    ).json()["key"]
    engine = make_engine(db_url)
    try:
        with write_session(make_sessionmaker(engine)) as s:
            for sc in (ids[1], ids[0], ids[1]):  # other, own, other: own is in the middle
                store(s, sc, make_result())
            store(s, ids[0], make_result(bias=(1500, -800, 600), valid_from=2e9, valid_to=2e9 + 60))
    finally:
        engine.dispose()
    limited = {"Authorization": f"Bearer {key}"}

    def first(headers: dict[str, str], params: dict[str, Any], n: int) -> list[Any]:
        with (
            httpx.Client(base_url=server.base_url, headers=headers, timeout=30) as c,
            connect_sse(c, "GET", API + "/events", params={"after": 0, **params}) as source,
        ):
            it = source.iter_sse()
            return [next(it) for _ in range(n)]

    got = first(limited, {}, 3)  # the own estimate, the own jump's two events: nothing else
    assert [e.event for e in got] == ["estimate.accepted", "estimate.accepted", "bias.jump"]
    assert {json.loads(e.data)["data"]["spacecraft_id"] for e in got} == {ids[0]}
    (jump,) = first(limited, {"types": "bias.jump"}, 1)
    assert jump.id == got[2].id
    # an unlimited key sees the other spacecraft's first event first
    (any_first,) = first(h, {}, 1)
    assert json.loads(any_first.data)["data"]["spacecraft_id"] == ids[1]


def test_webhook_events_of_a_spacecraft_limit_its_deliveries(
    client: TestClient, app: FastAPI, admin: dict[str, str]
) -> None:
    quiet, _ = _sc(client, admin, estimation={"webhook_events": ["bias.jump"]})
    loud, _ = _sc(client, admin)
    hook = _hook(client, admin, "https://ops.example/h", ["estimate.accepted", "bias.jump"])
    for sc in (quiet, loud):
        with write_session(app.state.sessionmaker) as s:
            store(s, sc, make_result(bias=(1000, -800, 600)))
            store(s, sc, make_result(bias=(1200, -800, 600), valid_from=2e9, valid_to=2e9 + 60))
    sent = [(j.spacecraft_id, j.params["type"]) for j in _webhook_jobs(app)]
    want = [(quiet, "bias.jump"), (loud, "bias.jump")]
    want += [(loud, "estimate.accepted")] * 2
    assert sorted(sent) == sorted(want)
    assert all(j.params["webhook_id"] == hook for j in _webhook_jobs(app))
    with app.state.sessionmaker() as s:  # the event log (and so the stream) keeps every type
        q = select(Event.type).where(Event.spacecraft_id == quiet)
        types = sorted(s.execute(q).scalars())
    assert types == ["bias.jump", "estimate.accepted", "estimate.accepted"]


def test_delete_webhook_stops_deliveries(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
) -> None:
    receiver = Receiver(fail=0)
    try:
        sc, _ = _sc(client, admin)
        hook = _hook(client, admin, receiver.url, ["estimate.accepted"])
        with write_session(app.state.sessionmaker) as s:
            store(s, sc, make_result())  # one delivery queued
        problem_of(client.delete(f"{API}/webhooks/{hook}", headers=operator), 403)
        problem_of(client.delete(f"{API}/webhooks/424242", headers=admin), 404)
        r = client.delete(f"{API}/webhooks/{hook}", headers=admin)
        assert r.status_code == 200 and r.json()["active"] is False
        listed = {w["id"]: w for w in client.get(API + "/webhooks", headers=admin).json()}
        assert listed[hook]["active"] is False  # kept, inactive
        w = Worker(app.state.sessionmaker, settings, strategy=FAST)
        while w.run_once():
            pass
        assert receiver.requests == []  # the pending delivery was not sent
        (job,) = _webhook_jobs(app)
        assert job.status in ("failed", "dead") and job.attempts == 1
        with write_session(app.state.sessionmaker) as s:
            store(s, sc, make_result(valid_from=2e9, valid_to=2e9 + 60))
        assert len(_webhook_jobs(app)) == 1  # no new delivery for an inactive webhook
        audit = client.get(API + "/audit", params={"action": "webhook.deactivate"}, headers=admin)
        assert audit.json()[0]["target"]["webhook_id"] == hook
    finally:
        receiver.close()


def test_approval_and_uplink_payloads(
    client: TestClient, app: FastAPI, admin: dict[str, str], operator: dict[str, str]
) -> None:
    sc, _ = _sc(client, admin, sensor={"counts_per_nT": 2.0})
    hook = _hook(client, admin, "https://ops.example/h", ["approval.created", "uplink.recorded"])
    with write_session(app.state.sessionmaker) as s:
        (est,) = store(s, sc, make_result(bias=(10.25, -3.0, 0.5)))
    ap = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals", json={"estimate_id": est.id}, headers=operator
    ).json()
    r = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals/{ap['id']}/uplink",
        json={"effective": "2026-03-20T06:00:00Z"},
        headers=operator,
    )
    assert r.status_code == 200, r.text
    jobs = _webhook_jobs(app)
    assert [j.params["type"] for j in jobs] == ["approval.created", "uplink.recorded"]
    with app.state.sessionmaker() as s:
        bodies = [json.loads(wh_svc.body_of(s.get(Event, j.params["event_id"]))) for j in jobs]
    created, uplinked = bodies
    assert created["type"] == "approval.created" and created["data"] == {
        "approval_id": ap["id"],
        "estimate_id": est.id,
        "bias_nT": [10.25, -3.0, 0.5],
        "counts": [21, -6, 1],  # 20.5 -> 21 and 1.0: half away from zero
        "approved_by": "test-operator",
        "spacecraft_id": sc,
        "event_id": jobs[0].params["event_id"],
    }
    assert uplinked["type"] == "uplink.recorded" and uplinked["data"] == {
        "approval_id": ap["id"],
        "estimate_id": est.id,
        "bias_nT": [10.25, -3.0, 0.5],
        "effective": "2026-03-20T06:00:00.000Z",
        "uplinked_by": "test-operator",
        "spacecraft_id": sc,
        "event_id": jobs[1].params["event_id"],
    }
    assert all(j.params["webhook_id"] == hook for j in jobs)


def test_cli_apikey_create_writes_an_audit_entry(
    client: TestClient, admin: dict[str, str], db_url: str, tmp_path: Path
) -> None:
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "apikey",
            "create",
            "--name",
            "cli-audited",
            "--role",
            "operator",
        ],
        cwd=tmp_path,
        env={"MAGBIAS_DATABASE_URL": db_url, "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    key = out.stdout.strip().splitlines()[-1]
    keys = {k["name"]: k for k in client.get(API + "/keys", headers=admin).json()}
    entries = client.get(API + "/audit", params={"action": "key.create"}, headers=admin).json()
    (entry,) = [e for e in entries if e["route"] == "magbias apikey create"]
    assert entry["target"] == {"id": keys["cli-audited"]["id"]}
    assert entry["method"] == "CLI" and entry["key"]["id"] is None
    assert entry["key"]["name"].startswith("cli:") and entry["client"]
    assert key not in json.dumps(entries)  # never the secret
