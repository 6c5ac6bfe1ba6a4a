"""Worker processes: BLAS pools limited per process, ``magbias worker --concurrency N``."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from sqlalchemy import select

from app.db import queue
from app.db.jobs_models import Job
from app.db.session import make_engine, make_sessionmaker
from app.jobs.pool import BLAS_ENV, child_env
from tests.helpers import ROOT

_PROBE = (
    "import json, numpy; from threadpoolctl import threadpool_info;"
    "before = [p['num_threads'] for p in threadpool_info()];"
    "from app.jobs.pool import limit_blas_threads;"
    "after = [p['num_threads'] for p in limit_blas_threads({n})];"
    "print(json.dumps([before, after]))"
)


def _probe(n: int, env: dict[str, str]) -> tuple[list[int], list[int]]:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE.format(n=n)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    before, after = json.loads(out.strip().splitlines()[-1])
    return before, after


def test_blas_threads_are_limited() -> None:
    env = {k: v for k, v in os.environ.items() if k not in BLAS_ENV}
    env["OPENBLAS_NUM_THREADS"] = "2"  # as if the machine had 2 cores, whatever it has
    before, after = _probe(1, env)
    assert after and all(n == 1 for n in after)
    assert before != after
    assert _probe(2, env)[1] == [2] * len(after)


def test_child_env_sizes_the_pools() -> None:
    env = child_env(3)
    assert all(env[k] == "3" for k in BLAS_ENV)


def test_concurrency_runs_that_many_worker_processes(db_url: str) -> None:
    engine = make_engine(db_url)
    factory = make_sessionmaker(engine)
    with factory() as s:
        ids = [queue.enqueue(s, kind="mystery", params={}, max_attempts=1).id for _ in range(2)]
        s.commit()
    env = {**os.environ, "MAGBIAS_DATABASE_URL": db_url, "MAGBIAS_WORKER_POLL_S": "0.2"}
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "worker", "--concurrency", "2", "--once"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    with factory() as s:
        jobs = list(s.execute(select(Job).where(Job.id.in_(ids))).scalars())
    engine.dispose()
    # each process ran at most one job (--once): two processes, so both ran, on two workers
    assert [j.status for j in jobs] == ["failed", "failed"]
    assert len({j.worker_id for j in jobs}) == 2


def test_concurrency_must_be_positive() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app.cli", "worker", "--concurrency", "0"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "--concurrency" in proc.stderr
