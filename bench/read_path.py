"""The read path against a real ``magbias serve`` (SQLite by default, or PostgreSQL):

1. Server CPU per request (the server process' user+system time, /proc) of
   ``GET /bias/current`` and ``GET /bias/history`` (a year of daily estimates of three
   methods: 1,095 rows) as ratios to ``GET /healthz``, measured in interleaved batches in the
   same server; min / median / max over the rounds. Targets: current <= 3x, history <= 20x.
   ``history`` repeats one request (after the first, the rendered answer is kept by its
   entity tag: the cost of polling); ``history uncached`` asks with a new ``to`` each time
   (the same rows, a new tag: the cost of rendering).
2. ``GET /ui/fleet`` with 100 spacecraft (each with a few estimates, passes and a job):
   wall time per page, min / median / max. Target <= 100 ms.
3. ``GET /bias/current`` from 32 concurrent clients for a few seconds: requests/s, p50, p99.

    python bench/read_path.py [--database-url postgresql+psycopg://...] [--rounds 7]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import itertools
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import numpy as np
from sqlalchemy import text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.db.jobs_models import Job  # noqa: E402
from app.db.migrate import upgrade_head  # noqa: E402
from app.db.models import Pass, Spacecraft  # noqa: E402
from app.db.session import make_engine, make_sessionmaker, write_session  # noqa: E402
from app.services.auth import create_key  # noqa: E402
from app.services.estimates import store_estimates  # noqa: E402
from app.services.spacecraft import validate_config  # noqa: E402
from calib_core import EstimateResult, iso_to_unix  # noqa: E402

DAY_S = 86_400.0
T_END = iso_to_unix("2026-12-01T00:00:00Z")
METHODS = ("orbit_geometry", "twostep", "attitude_ls")


def _result(method: str, t_end: float, rng: np.random.Generator) -> EstimateResult:
    return EstimateResult(
        method=method,
        bias_nT=np.array([1000.0, -800.0, 600.0]) + rng.normal(0, 10, 3),
        sigma_nT=rng.uniform(5, 60, 3),
        valid_axes=np.array([True, method != "orbit_geometry", method != "orbit_geometry"]),
        valid_from_unix=t_end - DAY_S,
        valid_to_unix=t_end,
        samples_used=8000,
        samples_rejected=80,
        windows=14,
        config={"method": method, "lookback_days": 1.0},
    )


def populate(url: str, n_spacecraft: int, days: int) -> tuple[str, int]:
    """A year of estimates for spacecraft 1; a few of everything for the others; a key."""
    engine = make_engine(url)
    factory = make_sessionmaker(engine)
    rng = np.random.default_rng(1)
    with write_session(factory) as s:
        key = create_key(s, name="bench", role="admin")[1]
        ids = []
        for i in range(n_spacecraft):
            sc = Spacecraft(name=f"BENCH-{i}", norad_id=40000 + i, config=validate_config({}))
            s.add(sc)
            s.flush()
            ids.append(sc.id)
            for k in range(3):
                s.add(
                    Pass(
                        spacecraft_id=sc.id,
                        start_unix=T_END - (k + 1) * DAY_S,
                        end_unix=T_END - k * DAY_S,
                        sample_count=1000,
                        modes=["EP"],
                        columns=[],
                        content_hash=f"{sc.id:032x}{k:032x}",
                        stored_bytes=1,
                    )
                )
            s.add(Job(kind="estimation", spacecraft_id=sc.id, params={}, max_attempts=3))
        s.flush()
        for d in range(days):
            t = T_END - (days - d) * DAY_S
            results = [_result(m, t, rng) for m in METHODS]
            store_estimates(s, ids[0], None, results, alert_sigma=5.0)
        for sc_id in ids[1:]:
            results = [_result(m, T_END - d * DAY_S, rng) for m in METHODS for d in range(2)]
            store_estimates(s, sc_id, None, results, alert_sigma=5.0)
        s.commit()
    engine.dispose()
    return key, ids[0]


@contextlib.contextmanager
def fresh_database(base_url: str | None) -> Iterator[str]:
    if base_url is None:
        with tempfile.TemporaryDirectory() as tmp:
            url = f"sqlite:///{Path(tmp) / 'read.db'}"
            upgrade_head(url)
            yield url
        return
    schema = f"bench_{uuid.uuid4().hex[:12]}"
    admin = make_engine(base_url)
    with admin.begin() as c:
        c.execute(text(f'CREATE SCHEMA "{schema}"'))
    url = (
        make_url(base_url)
        .update_query_dict({"options": f"-csearch_path={schema}"})
        .render_as_string(hide_password=False)
    )
    try:
        upgrade_head(url)
        yield url
    finally:
        with admin.begin() as c:
            c.execute(text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        admin.dispose()


@contextlib.contextmanager
def serve(url: str, workdir: Path, port: int) -> Iterator[subprocess.Popen[bytes]]:
    env = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": url,
        "MAGBIAS_PORT": str(port),
        "MAGBIAS_HOST": "127.0.0.1",
        "MAGBIAS_DEMO": "false",
        "MAGBIAS_LOG_LEVEL": "WARNING",
    }
    proc = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--no-scheduler"],
        cwd=workdir,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                    break
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError("server did not start")
            time.sleep(0.1)
        yield proc
    finally:
        proc.terminate()
        proc.wait(timeout=15)


def cpu_s(pid: int) -> float:
    """User + system CPU of a process, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def spread(values: list[float]) -> str:
    med = statistics.median(values)
    return f"min {min(values):7.2f}  median {med:7.2f}  max {max(values):7.2f}"


def server_cpu(pid: int, get: Callable[[], httpx.Response], n: int) -> float:
    c0 = cpu_s(pid)
    for _ in range(n):
        r = get()
        assert r.status_code in (200, 304), r.text[:300]
    return (cpu_s(pid) - c0) / n


def concurrent_load(base: str, path: str, headers: dict[str, str], seconds: float) -> str:
    lat: list[float] = []
    lock = threading.Lock()
    stop = time.monotonic() + seconds

    def client() -> None:
        with httpx.Client(base_url=base, headers=headers, timeout=30) as c:
            while time.monotonic() < stop:
                t0 = time.perf_counter()
                r = c.get(path)
                dt = time.perf_counter() - t0
                assert r.status_code == 200
                with lock:
                    lat.append(dt)

    t0 = time.perf_counter()
    with cf.ThreadPoolExecutor(32) as ex:
        for f in [ex.submit(client) for _ in range(32)]:
            f.result()
    wall = time.perf_counter() - t0
    q = np.quantile(lat, [0.5, 0.99]) * 1000
    return f"{len(lat) / wall:7.0f} req/s  p50 {q[0]:6.1f} ms  p99 {q[1]:6.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--database-url", default=None, help="PostgreSQL base URL (default SQLite)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument(
        "--batch", type=int, default=300, help="requests per batch (CPU is read in 10 ms ticks)"
    )
    ap.add_argument("--spacecraft", type=int, default=100)
    ap.add_argument("--days", type=int, default=365)
    ap.add_argument("--load-seconds", type=float, default=5.0)
    args = ap.parse_args()
    with fresh_database(args.database_url) as url, tempfile.TemporaryDirectory() as tmp:
        key, sc = populate(url, args.spacecraft, args.days)
        port = 18000 + os.getpid() % 1000
        base = f"http://127.0.0.1:{port}"
        auth = {"Authorization": f"Bearer {key}"}
        with serve(url, Path(tmp), port) as proc, httpx.Client(base_url=base, timeout=30) as c:
            cur = f"/api/v1/spacecraft/{sc}/bias/current"
            hist = f"/api/v1/spacecraft/{sc}/bias/history"
            assert len(c.get(hist, headers=auth).json()) == 3 * args.days
            tag = c.get(cur, headers=auth).headers["etag"]
            distinct = itertools.count(1)
            gets = {
                "healthz": lambda: c.get("/healthz"),
                "current": lambda: c.get(cur, headers=auth),
                "current 304": lambda: c.get(cur, headers={**auth, "If-None-Match": tag}),
                "history": lambda: c.get(hist, headers=auth),
                # a new `to` each time (past the last epoch: the same rows): never a cached answer
                "history uncached": lambda: c.get(
                    hist, params={"to": str(T_END + next(distinct))}, headers=auth
                ),
            }
            for g in gets.values():  # warm up
                g()
            ratios: dict[str, list[float]] = {k: [] for k in gets if k != "healthz"}
            health_ms: list[float] = []
            for _ in range(args.rounds):
                base_cpu = server_cpu(proc.pid, gets["healthz"], args.batch)
                health_ms.append(base_cpu * 1000)
                for name in ratios:
                    n = max(args.batch // 5, 5) if name.startswith("history") else args.batch
                    ratios[name].append(server_cpu(proc.pid, gets[name], n) / base_cpu)
            db = "PostgreSQL" if args.database_url else "SQLite"
            print(f"server CPU per request, {db}, {args.rounds} rounds, ratio to /healthz:")
            print(f"  /healthz           ms   {spread(health_ms)}")
            for name, v in ratios.items():
                print(f"  {name:18s} x    {spread(v)}")
            page = c.get("/ui/login").text
            token = re.search(r'name="token" value="([^"]+)"', page)
            assert token is not None
            c.post("/ui/login", data={"key": key, "token": token.group(1)})
            fleet_ms = []
            for _ in range(args.rounds):
                t0 = time.perf_counter()
                r = c.get("/ui/fleet")
                fleet_ms.append((time.perf_counter() - t0) * 1000)
                assert r.status_code == 200 and f"BENCH-{args.spacecraft - 1}" in r.text
            print(f"/ui/fleet, {args.spacecraft} spacecraft, ms: {spread(fleet_ms)}")
            print(
                f"32 clients, {args.load_seconds:g} s, bias/current: "
                + concurrent_load(base, cur, auth, args.load_seconds)
            )


if __name__ == "__main__":
    main()
