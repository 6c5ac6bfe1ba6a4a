"""``magbias serve --workers N``: N HTTP processes under uvicorn's supervisor, the job worker
and the scheduler once, in the supervisor."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import httpx
from sqlalchemy import select

from app.db import queue
from app.db.jobs_models import Job
from app.db.session import make_engine, make_sessionmaker
from tests.helpers import ROOT
from tests.helpers.servers import free_port


def _children(pid: int) -> list[int]:
    """The HTTP processes uvicorn spawned under ``pid`` (not multiprocessing's tracker)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmdline:
            out.append(int(stat.parent.name))
    return out


def test_serve_with_two_http_processes(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'w.db'}"
    port = free_port()
    env = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": url,
        "MAGBIAS_PORT": str(port),
        "MAGBIAS_DEMO": "false",
        "MAGBIAS_WORKER_POLL_S": "0.2",
    }
    err = (tmp_path / "serve.err").open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--workers", "2"],
        cwd=tmp_path,
        env={**env, "PYTHONPATH": str(ROOT)},
        stdout=subprocess.DEVNULL,
        stderr=err,
    )
    base = f"http://127.0.0.1:{port}"
    engine = None
    try:
        deadline = time.monotonic() + 90
        while len(_children(proc.pid)) < 2 or not _ready(base):
            assert proc.poll() is None, (tmp_path / "serve.err").read_text()[-3000:]
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.2)
        time.sleep(1.0)
        assert len(_children(proc.pid)) == 2
        key = (tmp_path / "magbias-admin.key").read_text().strip()
        headers = {"Authorization": f"Bearer {key}"}
        for _ in range(20):
            assert httpx.get(base + "/api/v1/spacecraft", headers=headers).status_code == 200
        # the job worker runs in the supervisor process
        engine = make_engine(url)
        factory = make_sessionmaker(engine)
        with factory() as s:
            jid = queue.enqueue(s, kind="mystery", params={}, max_attempts=1).id
            s.commit()
        while True:
            with factory() as s:
                job = s.execute(select(Job).where(Job.id == jid)).scalar_one()
            if job.status == "failed":
                break
            assert time.monotonic() < deadline + 30, job.status
            time.sleep(0.2)
        assert job.worker_id is not None and f":{proc.pid}:" in job.worker_id
    finally:
        if engine is not None:
            engine.dispose()
        proc.terminate()
        proc.wait(timeout=60)
        err.close()
    assert proc.returncode == 0


def _ready(base: str) -> bool:
    try:
        return httpx.get(base + "/readyz", timeout=1).status_code == 200
    except httpx.HTTPError:
        return False


def test_workers_must_be_positive() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "serve", "--workers", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--workers" in proc.stderr
