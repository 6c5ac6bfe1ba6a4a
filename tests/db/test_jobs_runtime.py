"""Single-machine mode: the worker and the scheduler inside the app (as ``magbias serve`` runs
them) and the ``magbias scheduler --once`` / ``magbias worker --once`` processes."""

from __future__ import annotations

import datetime as dt
import os
import subprocess
import sys
import time
from pathlib import Path

from fastapi.testclient import TestClient
from sqlalchemy import select

from app.db.jobs_models import Job
from app.db.models import Spacecraft
from app.main import create_app
from app.services.auth import create_key
from app.settings import Settings
from tests.helpers import ROOT
from tests.helpers.api import bearer
from tests.helpers.factories import make_telemetry, spacecraft_payload, telemetry_csv

CSV = {"Content-Type": "text/csv"}


def test_in_process_worker_runs_jobs(settings: Settings) -> None:
    fast = settings.model_copy(
        update={"worker_poll_s": 0.05, "scheduler_poll_s": 0.05, "job_heartbeat_s": 0.2}
    )
    app = create_app(fast, worker=True, scheduler=True)
    with TestClient(app) as c:
        with app.state.sessionmaker() as s:
            h = bearer(create_key(s, name="k", role="admin")[1])
        sc = c.post("/api/v1/spacecraft", json=spacecraft_payload(), headers=h).json()["id"]
        r = c.post(
            f"/api/v1/spacecraft/{sc}/passes",
            content=telemetry_csv(make_telemetry(n=30)),
            headers={**h, **CSV},
        )
        assert r.status_code == 201
        # a range without data: the job fails at once, which is enough to see it run
        jid = c.post(
            f"/api/v1/spacecraft/{sc}/estimations",
            json={"from": "2031-01-01", "to": "2031-01-02"},
            headers=h,
        ).json()["job_id"]
        deadline = time.monotonic() + 20
        while (job := c.get(f"/api/v1/jobs/{jid}", headers=h).json())["status"] != "failed":
            assert time.monotonic() < deadline, job
            time.sleep(0.05)
        assert job["status"] == "failed" and "no samples" in job["error"]
        # the in-process scheduler ran too, but the spacecraft's latest nightly slot is older
        # than the spacecraft: no scheduled job
        with app.state.sessionmaker() as s:
            slots = s.execute(select(Job.schedule_slot).where(Job.spacecraft_id == sc)).all()
        assert all(slot is None for (slot,) in slots)


def _cli(args: list[str], db_url: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "MAGBIAS_DATABASE_URL": db_url, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_scheduler_and_worker_processes_once(
    settings: Settings, db_url: str, tmp_path: Path
) -> None:
    app = create_app(settings)
    created = dt.datetime(2020, 1, 1, tzinfo=dt.UTC)  # every recent slot counts
    with app.state.sessionmaker() as s:
        s.add(Spacecraft(name="NIGHTLY", norad_id=1, config={}, created_at=created))
        s.commit()
    outs = [_cli(["scheduler", "--once"], db_url, tmp_path) for _ in range(2)]
    assert [o.returncode for o in outs] == [0, 0], outs[0].stderr
    assert outs[0].stdout.strip().endswith("enqueued 1 recalibration job(s)")
    assert outs[1].stdout.strip().endswith("enqueued 0 recalibration job(s)")
    with app.state.sessionmaker() as s:
        (job,) = s.execute(select(Job)).scalars()
    assert job.status == "queued" and job.schedule_slot is not None
    assert job.params["trigger"] == "schedule"
    # one worker pass: no TLE, no data, so the job fails (without retry) with the reason
    w = _cli(["worker", "--once"], db_url, tmp_path)
    assert w.returncode == 0, w.stderr
    with app.state.sessionmaker() as s:
        done = s.get(Job, job.id)
    assert done is not None and done.status == "failed" and done.attempts == 1
    assert "no samples" in (done.error or "")
