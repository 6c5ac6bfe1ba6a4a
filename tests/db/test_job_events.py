"""Job lifecycle events: ``job.started`` with the claim and ``job.succeeded`` with the completion,
each in the transaction of the job's state change (none for a rolled-back completion or one
fenced off by a lost lease), read from a real ``GET /events`` stream with httpx-sse while a
worker runs a job that succeeds and one that fails; keys limited to a spacecraft see only its
jobs' events; webhooks subscribe to the new types; webhook deliveries have no job events; the
dashboard's stream starts after the page's ``after`` and resumes after ``Last-Event-ID``."""

from __future__ import annotations

import datetime as dt
import json
import re
import threading
from functools import cache
from typing import Any

import httpx
import pytest
from httpx_sse import connect_sse
from sqlalchemy import select
from sqlalchemy.orm import Session, sessionmaker

from app.db import queue
from app.db.jobs_models import Job
from app.db.models import Spacecraft
from app.db.oploop_models import Event
from app.db.session import write_session
from app.jobs.worker import Worker
from app.services import events as ev_svc
from app.settings import Settings
from app.telemetry_io import write_pass_csv
from calib_core import Simulation, SimulationSpec, iso_to_unix, schedule_for, simulate
from tests.helpers.estimates import make_result, store
from tests.helpers.factories import spacecraft_payload
from tests.helpers.servers import LiveServer
from tests.service.test_webhooks import FAST, Receiver

API = "/api/v1"
START = iso_to_unix("2026-03-20T00:00:00Z")
IGRF = {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}
T0 = dt.datetime(2026, 3, 20, 12, 0, 0, tzinfo=dt.UTC)


@cache
def _sim() -> Simulation:
    """8 h of Earth pointing at 30 s: enough for orbit_geometry with the IGRF mean."""
    spec = SimulationSpec(
        start_unix=START,
        hours=8.0,
        step_s=30.0,
        bias_nT=(1000.0, -800.0, 600.0),
        schedule=schedule_for("earth"),
    )
    return simulate(spec)


def _events(sessions: sessionmaker[Session], type_: str) -> list[Event]:
    with sessions() as s:
        q = select(Event).where(Event.type == type_).order_by(Event.id)
        return list(s.execute(q).scalars())


def _test_job(sessions: sessionmaker[Session], sc: int) -> int:
    with sessions() as s:
        s.add(Spacecraft(id=sc, name=f"EV-{sc}", norad_id=25544, config={}, created_at=T0))
        s.commit()
        return queue.enqueue(
            s,
            kind="estimation",
            params={"method": "twostep"},
            max_attempts=3,
            spacecraft_id=sc,
            now=T0,
        ).id


def test_events_commit_and_roll_back_with_the_state_change(
    sessions: sessionmaker[Session],
) -> None:
    jid = _test_job(sessions, 9001)
    job = queue.claim(sessions, "w1", lease_s=30.0, now=T0, on_claim=ev_svc.job_started)
    assert job is not None and job.id == jid
    (started,) = _events(sessions, "job.started")
    assert started.data["job_id"] == jid and started.data["state"] == "running"
    assert started.data["spacecraft_name"] == "EV-9001" and started.spacecraft_id == 9001
    assert started.data["started"] == "2026-03-20T12:00:00.000Z" and started.data["attempt"] == 1

    def broken(s: Session) -> dict[str, Any]:
        raise RuntimeError("store failed")

    with pytest.raises(RuntimeError):
        queue.complete(sessions, job, broken, on_done=ev_svc.job_succeeded)
    assert _events(sessions, "job.succeeded") == []  # rolled back with the completion
    with sessions() as s:
        assert queue.get_job(s, jid).status == "running"
    # another worker's claim after the lease expired: the first one is fenced off
    again = queue.claim(
        sessions, "w2", lease_s=30.0, now=T0 + dt.timedelta(seconds=31), on_claim=ev_svc.job_started
    )
    assert again is not None and again.attempt == 2
    assert not queue.complete(sessions, job, lambda s: {}, on_done=ev_svc.job_succeeded)
    assert _events(sessions, "job.succeeded") == []
    lost = queue.fail(
        sessions, job, "late", retryable=False, strategy=FAST, on_final=ev_svc.job_ended_badly
    )
    assert lost is None and _events(sessions, "job.failed") == []
    assert [e.data["attempt"] for e in _events(sessions, "job.started")] == [1, 2]
    done = T0 + dt.timedelta(seconds=40)
    ok = queue.complete(
        sessions,
        again,
        lambda s: {"estimate_id": 7, "big": [0] * 10},
        now=done,
        on_done=ev_svc.job_succeeded,
    )
    assert ok
    (succeeded,) = _events(sessions, "job.succeeded")
    assert succeeded.data["state"] == "succeeded" and succeeded.data["result"] == {"estimate_id": 7}
    assert succeeded.data["finished"] == "2026-03-20T12:00:40.000Z"
    assert succeeded.data["duration_s"] == pytest.approx(9.0)  # from the second attempt's claim
    # a failing claim hook rolls the claim back: the job stays due, nothing is emitted
    jid2 = _test_job(sessions, 9002)

    def refuse(s: Session, j: queue.ClaimedJob) -> None:
        ev_svc.job_started(s, j)
        raise RuntimeError("event table unavailable")

    with pytest.raises(RuntimeError):
        queue.claim(sessions, "w3", lease_s=30.0, now=T0, on_claim=refuse)
    with sessions() as s:
        assert queue.get_job(s, jid2).status == "queued"
    assert len(_events(sessions, "job.started")) == 2


def _sc(server: LiveServer, name: str, tle: list[str] | None = None) -> int:
    body = spacecraft_payload(name=name, **({"tle": tle} if tle else {}))
    r = httpx.post(server.base_url + API + "/spacecraft", json=body, headers=server.headers())
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _key(server: LiveServer, name: str, spacecraft: list[str]) -> dict[str, str]:
    r = httpx.post(
        server.base_url + API + "/keys",
        json={"name": name, "role": "operator", "spacecraft": spacecraft},
        headers=server.headers(),
    )
    assert r.status_code == 201, r.text
    return server.headers(r.json()["key"])


def _read(server: LiveServer, headers: dict[str, str], n: int, **params: Any) -> list[Any]:
    with (
        httpx.Client(base_url=server.base_url, headers=headers, timeout=60) as c,
        connect_sse(c, "GET", API + "/events", params=params) as source,
    ):
        it = source.iter_sse()
        return [next(it) for _ in range(n)]


def test_job_events_on_the_stream_and_scoped(
    server: LiveServer, sessions: sessionmaker[Session], db_url: str
) -> None:
    sim = _sim()
    names = [f"JOBEV-OK-{server.base_url[-5:]}", f"JOBEV-FAIL-{server.base_url[-5:]}"]
    ok_sc = _sc(server, names[0], [sim.tle.line1, sim.tle.line2])
    fail_sc = _sc(server, names[1])
    own, other = _key(server, "ev-own", names[:1]), _key(server, "ev-other", names[1:])
    receiver = Receiver(fail=0)
    try:
        hook = httpx.post(
            server.base_url + API + "/webhooks",
            json={"url": receiver.url, "events": ["job.started", "job.succeeded"]},
            headers=server.headers(),
        )
        assert hook.status_code == 201, hook.text
        r = httpx.post(
            f"{server.base_url}{API}/spacecraft/{ok_sc}/passes",
            content=write_pass_csv(sim.telemetry),
            headers={**own, "Content-Type": "text/csv"},
        )
        assert r.status_code == 201, r.text
        body = {"method": "orbit_geometry", "from": START, "to": START + 8 * 3600, "config": IGRF}
        ok_job = httpx.post(
            f"{server.base_url}{API}/spacecraft/{ok_sc}/estimations", json=body, headers=own
        ).json()["job_id"]
        # no samples: this one fails at once
        fail_job = httpx.post(
            f"{server.base_url}{API}/spacecraft/{fail_sc}/estimations", json={}, headers=other
        ).json()["job_id"]

        got: dict[str, list[Any]] = {}
        ready = threading.Barrier(3)

        def listen(label: str, headers: dict[str, str], n: int) -> None:
            # the stream starts with new events only: opened before the worker runs
            with (
                httpx.Client(base_url=server.base_url, headers=headers, timeout=60) as c,
                connect_sse(c, "GET", API + "/events") as source,
            ):
                it = source.iter_sse()
                ready.wait(timeout=30)
                got[label] = [next(it) for _ in range(n)]

        threads = [
            threading.Thread(target=listen, args=("own", own, 3)),  # started, estimate, succeeded
            threading.Thread(target=listen, args=("other", other, 2)),  # started, failed
        ]
        for t in threads:
            t.start()
        ready.wait(timeout=30)
        settings = Settings(database_url=db_url, demo=False, job_retry_base_s=0.0)
        worker = Worker(sessions, settings, strategy=FAST)
        while worker.run_once():  # the two jobs, then the two webhook deliveries
            pass
        for t in threads:
            t.join(timeout=60)
    finally:
        receiver.close()

    own_ev, other_ev = got["own"], got["other"]
    assert [e.event for e in own_ev] == ["job.started", "estimate.accepted", "job.succeeded"]
    assert [e.event for e in other_ev] == ["job.started", "job.failed"]
    docs = [json.loads(e.data) for e in own_ev]
    assert {d["data"]["spacecraft_id"] for d in docs} == {ok_sc}
    assert {json.loads(e.data)["data"]["spacecraft_id"] for e in other_ev} == {fail_sc}
    started, accepted, succeeded = (d["data"] for d in docs)
    api_job = httpx.get(f"{server.base_url}{API}/jobs/{ok_job}", headers=own).json()
    assert api_job["status"] == "succeeded"
    assert started["job_id"] == succeeded["job_id"] == ok_job
    assert started["state"] == "running" and succeeded["state"] == "succeeded"
    assert started["spacecraft_name"] == names[0] and started["kind"] == "estimation"
    assert started["finished"] is None and started["started"] == succeeded["started"]
    assert succeeded["result"]["estimate_id"] == api_job["result"]["estimate_id"]
    assert accepted["estimate_id"] == api_job["result"]["estimate_id"]
    assert succeeded["duration_s"] >= 0 and succeeded["finished"] >= succeeded["started"]
    failed = json.loads(other_ev[1].data)["data"]
    assert failed["job_id"] == fail_job and failed["state"] == "failed"
    assert "no samples" in failed["error"]
    # the webhook got the two events of each job it subscribed to, no others; its own
    # delivery jobs emitted nothing
    sent = sorted(
        json.loads(b)["type"] + f":{json.loads(b)['data']['job_id']}" for _, b in receiver.requests
    )
    assert sent == sorted(
        [f"job.started:{ok_job}", f"job.started:{fail_job}", f"job.succeeded:{ok_job}"]
    )
    with sessions() as s:
        hook_jobs = set(s.execute(select(Job.id).where(Job.kind == "webhook")).scalars())
        job_types = ("job.started", "job.succeeded", "job.failed", "job.dead")
        job_events = s.execute(select(Event).where(Event.type.in_(job_types))).scalars().all()
    assert len(hook_jobs) == 3
    assert {e.data["job_id"] for e in job_events} == {ok_job, fail_job}
    # an unlimited key replays every job event from the start
    types = ["job.started", "job.succeeded", "job.failed"]
    every = _read(server, server.headers(), 4, after=0, types=types)
    assert sorted(e.event for e in every) == sorted([*types, "job.started"])


def test_dashboard_stream_resumes_from_the_page_then_last_event_id(
    server: LiveServer, sessions: sessionmaker[Session]
) -> None:
    sc = _sc(server, f"JOBEV-UI-{server.base_url[-5:]}")
    with write_session(sessions) as s:
        for k in range(3):
            store(s, sc, make_result(valid_from=2e9 + k, valid_to=2e9 + k + 60))
    ids = [e.id for e in _events(sessions, "estimate.accepted")][-3:]
    with httpx.Client(base_url=server.base_url, timeout=60) as c:
        page = c.get("/ui/login", params={"next": "/ui/fleet"})
        token = re.search(r'name="token" value="([^"]+)"', page.text)
        assert token is not None
        r = c.post(
            "/ui/login",
            data={"key": server.admin_key, "token": token.group(1), "next": "/ui/fleet"},
        )
        assert r.status_code == 303 and c.cookies  # signed in: the cookie is set

        def first(after: int, last: str | None) -> int:
            hdr = {"Last-Event-ID": last} if last else {}
            with connect_sse(c, "GET", "/ui/events", params={"after": after}, headers=hdr) as src:
                return int(next(src.iter_sse()).id)

        assert first(ids[0], None) == ids[1]  # the page's ``after``
        assert first(ids[0], str(ids[1])) == ids[2]  # a reconnection resumes after its last
        assert first(ids[1], str(ids[0])) == ids[2]  # never before the page's ``after``
