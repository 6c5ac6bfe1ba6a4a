"""Webhooks and events: registration (secret shown once), deliveries signed per Standard
Webhooks and verified with the independent ``standardwebhooks`` package, retried with back-off
after the receiver fails twice, across restarts of the worker process; the delivery log; the
events of jobs and estimates; the SSE stream read with ``httpx-sse``."""

from __future__ import annotations

import base64
import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import Any

import httpx
import pytest
import standardwebhooks
from fastapi import FastAPI
from fastapi.testclient import TestClient
from httpx_sse import connect_sse
from sqlalchemy import select

from app.db.oploop_models import Event
from app.db.retry import RetryStrategy
from app.db.session import make_engine, make_sessionmaker, write_session
from app.jobs.worker import Worker
from app.settings import Settings
from tests.helpers.api import problem_of
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload
from tests.helpers.servers import LiveServer

API = "/api/v1"
FAST = RetryStrategy(max_attempts=3, base_s=0.2, factor=2.0, max_s=1.0)


class Receiver:
    """A webhook receiver on loopback that answers 500 to its first ``fail`` requests."""

    def __init__(self, fail: int) -> None:
        self.fail = fail
        self.requests: list[tuple[dict[str, str], bytes]] = []
        outer = self

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self) -> None:
                body = self.rfile.read(int(self.headers["content-length"]))
                outer.requests.append(({k.lower(): v for k, v in self.headers.items()}, body))
                self.send_response(500 if len(outer.requests) <= outer.fail else 204)
                self.send_header("content-length", "0")
                self.end_headers()

            def log_message(self, *args: Any) -> None:
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/hook"
        self.thread = threading.Thread(target=self.server.serve_forever, daemon=True)
        self.thread.start()

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()


@pytest.fixture
def receiver() -> Iterator[Receiver]:
    r = Receiver(fail=2)
    yield r
    r.close()


def _sc(client: TestClient, admin: dict[str, str]) -> int:
    r = client.post(API + "/spacecraft", json=spacecraft_payload(), headers=admin)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _hook(client: TestClient, admin: dict[str, str], url: str, events: list[str]) -> dict:
    r = client.post(API + "/webhooks", json={"url": url, "events": events}, headers=admin)
    assert r.status_code == 201, r.text
    return dict(r.json())


def test_registration_secret_once_and_checks(
    client: TestClient, admin: dict[str, str], operator: dict[str, str]
) -> None:
    hook = _hook(client, admin, "https://ops.example/h", ["bias.jump", "job.dead", "bias.jump"])
    assert hook["events"] == ["bias.jump", "job.dead"]
    assert hook["secret"].startswith("whsec_")
    assert len(base64.b64decode(hook["secret"][6:])) == 32
    listed = client.get(API + "/webhooks", headers=admin)
    assert hook["secret"] not in listed.text and listed.json()[0]["id"] == hook["id"]
    bad = client.post(
        API + "/webhooks", json={"url": "ftp://x/y", "events": ["bias.jump"]}, headers=admin
    )
    assert problem_of(bad, 422)["errors"][0]["field"] == "body.url"
    bad = client.post(
        API + "/webhooks", json={"url": "https://x/y", "events": ["bias.up"]}, headers=admin
    )
    assert problem_of(bad, 422)["errors"][0]["field"] == "body.events"
    problem_of(
        client.post(
            API + "/webhooks", json={"url": "https://x/y", "events": ["job.dead"]}, headers=operator
        ),
        403,
    )
    # the audit log records the registration, not the secret
    audit = client.get(API + "/audit", params={"action": "webhook.create"}, headers=admin)
    assert audit.json()[0]["target"]["id"] == hook["id"] and hook["secret"] not in audit.text


def _worker_process(db_url: str, cwd: Path) -> None:
    """One attempt by a fresh ``magbias worker --once`` process."""
    env = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": db_url,
        "MAGBIAS_JOB_RETRY_BASE_S": "0.2",
        "MAGBIAS_JOB_RETRY_MAX_S": "1",
        "MAGBIAS_LOG_JSON": "false",
    }
    out = subprocess.run(
        [sys.executable, "-m", "app.cli", "worker", "--once"],
        cwd=cwd,
        env=env,
        capture_output=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr.decode()[-2000:]


def _due_webhook_jobs(app: FastAPI) -> int:
    from app.db.jobs_models import Job

    with app.state.sessionmaker() as s:
        jobs = s.execute(select(Job).where(Job.kind == "webhook")).scalars().all()
        return sum(1 for j in jobs if j.status == "queued")


def test_signed_delivery_retried_across_worker_restarts(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
    receiver: Receiver,
    tmp_path: Path,
) -> None:
    hook = _hook(client, admin, receiver.url, ["approval.created"])
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        (est,) = store(s, sc, make_result())
    ap = client.post(
        f"{API}/spacecraft/{sc}/bias/approvals", json={"estimate_id": est.id}, headers=operator
    )
    assert ap.status_code == 201, ap.text
    assert _due_webhook_jobs(app) == 1

    # attempts 1 and 2: each by a worker process of its own (a restart between them)
    _worker_process(settings.database_url, tmp_path)
    assert len(receiver.requests) == 1
    time.sleep(0.3)  # the back-off of the first failure (0.2 s)
    _worker_process(settings.database_url, tmp_path)
    assert len(receiver.requests) == 2
    # attempt 3: an in-process worker on an engine of its own
    engine = make_engine(settings.database_url)
    try:
        w = Worker(make_sessionmaker(engine), settings, strategy=FAST)
        deadline = time.monotonic() + 10
        while not w.run_once():
            assert time.monotonic() < deadline, "the retry never became due"
            time.sleep(0.1)
    finally:
        engine.dispose()
    assert len(receiver.requests) == 3

    verifier = standardwebhooks.Webhook(hook["secret"])
    ids = set()
    for headers, body in receiver.requests:
        payload = verifier.verify(body, headers)  # raises on a bad signature
        assert payload["type"] == "approval.created"
        assert payload["data"]["approval_id"] == ap.json()["id"]
        assert payload["data"]["spacecraft_id"] == sc
        ids.add(headers["webhook-id"])
    assert len(ids) == 1  # one message id across the retries: the receiver's idempotency key
    headers, body = receiver.requests[-1]
    with pytest.raises(standardwebhooks.WebhookVerificationError):
        verifier.verify(body.replace(b"approval", b"apprOval"), headers)
    with pytest.raises(standardwebhooks.WebhookVerificationError):
        standardwebhooks.Webhook("whsec_" + base64.b64encode(b"k" * 32).decode()).verify(
            body, headers
        )

    log = client.get(f"{API}/webhooks/{hook['id']}/deliveries", headers=admin).json()
    assert [(d["attempt"], d["ok"], d["status_code"]) for d in reversed(log)] == [
        (1, False, 500),
        (2, False, 500),
        (3, True, 204),
    ]
    job = client.get(f"{API}/jobs/{log[0]['job_id']}", headers=admin).json()
    assert job["status"] == "succeeded" and job["attempts"] == 3


def test_job_and_estimate_events(
    client: TestClient,
    app: FastAPI,
    settings: Settings,
    admin: dict[str, str],
    operator: dict[str, str],
) -> None:
    sc = _sc(client, admin)
    with write_session(app.state.sessionmaker) as s:
        store(s, sc, make_result(bias=(1000, -800, 600)))
        store(s, sc, make_result(bias=(1100, -800, 600), valid_from=2e9, valid_to=2e9 + 3600))
    # an estimation without data fails at once: job.failed
    job = client.post(f"{API}/spacecraft/{sc}/estimations", json={}, headers=operator).json()
    Worker(app.state.sessionmaker, settings, strategy=FAST).run_once()
    with app.state.sessionmaker() as s:
        evs = s.execute(select(Event).order_by(Event.id)).scalars().all()
    assert [e.type for e in evs] == [
        "estimate.accepted",
        "estimate.accepted",
        "bias.jump",
        "job.started",
        "job.failed",
    ]
    assert evs[2].data["alert"]["axes"] == ["x"]
    assert evs[3].data["job_id"] == job["job_id"] and evs[3].data["state"] == "running"
    assert evs[4].data["job_id"] == job["job_id"] and "no samples" in evs[4].data["error"]
    assert evs[4].data["state"] == "failed" and evs[4].data["attempt"] == 1
    assert all(e.spacecraft_id == sc for e in evs)


def test_sse_stream_with_httpx_sse(server: LiveServer, db_url: str) -> None:
    h = server.headers()
    sc = httpx.post(
        server.base_url + API + "/spacecraft", json=spacecraft_payload(), headers=h
    ).json()["id"]
    engine = make_engine(db_url)
    try:
        with write_session(make_sessionmaker(engine)) as s:
            (est,) = store(s, sc, make_result())
    finally:
        engine.dispose()
    got: list[Any] = []
    with (
        httpx.Client(base_url=server.base_url, headers=h, timeout=30) as c,
        connect_sse(c, "GET", API + "/events", params={"after": 0}) as source,
    ):
        assert source.response.headers["content-type"].startswith("text/event-stream")
        it = source.iter_sse()
        first = next(it)  # the stored estimate's event, from before the stream opened
        got.append(first)
        # an approval made by another client arrives on the open stream
        r = httpx.post(
            f"{server.base_url}{API}/spacecraft/{sc}/bias/approvals",
            json={"estimate_id": est.id},
            headers=h,
        )
        assert r.status_code == 201, r.text
        got.append(next(it))
    assert [e.event for e in got] == ["estimate.accepted", "approval.created"]
    data = json.loads(got[1].data)
    assert data["type"] == "approval.created" and data["data"]["approval_id"] == r.json()["id"]
    assert int(got[1].id) > int(got[0].id)
    # resuming after the first event with Last-Event-ID gives the second again
    with (
        httpx.Client(
            base_url=server.base_url, headers={**h, "Last-Event-ID": got[0].id}, timeout=30
        ) as c,
        connect_sse(c, "GET", API + "/events") as source,
    ):
        again = next(source.iter_sse())
    assert again.id == got[1].id and again.event == "approval.created"
