"""Background-job and corrected-data benchmark on PostgreSQL.

1. Job throughput: estimation jobs (orbit_geometry, IGRF mean) of one day of 1 Hz Earth-
   pointing data each (86,400 samples, simulated) run by 1 and then 2 ``magbias worker``
   processes; jobs/min from the first job started to the last one finished (the database's
   timestamps), and wall time including the workers' start-up.
2. Corrected-data export: ``GET /spacecraft/{id}/corrected`` of one day of 10 Hz data
   (864,000 samples in 24 passes) from a real ``magbias serve``, CSV and JSON, in samples/s
   (first byte requested to last byte received); and the same stream in-process (no HTTP).
   Target: >= 1,000,000 samples/s.

Runs in a fresh schema of the database, dropped afterwards.

    python bench/jobs.py [--database-url postgresql+psycopg://postgres@127.0.0.1:5432/db]
                         [--jobs 12]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
from sqlalchemy import func, select, text
from sqlalchemy.engine import make_url

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from app.db import queue  # noqa: E402
from app.db.jobs_models import Job  # noqa: E402
from app.db.migrate import upgrade_head  # noqa: E402
from app.db.models import Spacecraft, TleRecord  # noqa: E402
from app.db.session import make_engine, make_sessionmaker  # noqa: E402
from app.services import corrected as corr  # noqa: E402
from app.services import corrected_formats as corr_fmt  # noqa: E402
from app.services import passes as pass_svc  # noqa: E402
from app.services.estimates import estimation_params, store_estimates  # noqa: E402
from app.services.spacecraft import validate_config  # noqa: E402
from app.storage.codec import content_hash, encode_telemetry  # noqa: E402
from calib_core import SimulationSpec, iso_to_unix, schedule_for, simulate  # noqa: E402

START = iso_to_unix("2026-03-20T00:00:00Z")
DAY_S = 86_400.0
DEFAULT_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/magbias_jobs_dev"


@contextlib.contextmanager
def fresh_schema(base_url: str) -> Iterator[str]:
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


def add_spacecraft(factory, name: str, tle, config: dict) -> int:
    with factory() as s:
        sc = Spacecraft(name=name, norad_id=tle.norad_id, config=validate_config(config))
        s.add(sc)
        s.flush()
        s.add(
            TleRecord(
                spacecraft_id=sc.id, epoch_unix=tle.epoch_unix, line1=tle.line1, line2=tle.line2
            )
        )
        s.commit()
        return sc.id


def store_passes(factory, sc: int, tm, parts: int) -> None:
    n = len(tm)
    for k in range(parts):
        part = tm.select(slice(k * n // parts, (k + 1) * n // parts))
        prepared = pass_svc.PreparedPass(part, encode_telemetry(part), content_hash(part))
        pass_svc.store_pass(factory, sc, prepared)


def run_workers(
    url: str, factory, sc: int, config: dict, n_jobs: int, n_workers: int, pool: bool = False
) -> dict:
    """``n_workers`` separate ``magbias worker`` processes, or (``pool``) one
    ``magbias worker --concurrency n_workers``."""
    ids = []
    with factory() as s:
        for _ in range(n_jobs):
            params = estimation_params(
                config=config, method=None, from_unix=START, to_unix=START + DAY_S, trigger="api"
            )
            ids.append(
                queue.enqueue(
                    s, kind="estimation", spacecraft_id=sc, params=params, max_attempts=1
                ).id
            )
    env = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": url,
        "MAGBIAS_WORKER_POLL_S": "0.1",
        "MAGBIAS_LOG_LEVEL": "WARNING",
        "PYTHONPATH": str(ROOT),
    }
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "app.cli", "worker"]
    if pool:
        procs = [subprocess.Popen([*cmd, "--concurrency", str(n_workers)], env=env, cwd=ROOT)]
    else:
        procs = [subprocess.Popen(cmd, env=env, cwd=ROOT) for _ in range(n_workers)]
    try:
        while True:
            with factory() as s:
                left = s.execute(
                    select(func.count()).where(
                        Job.id.in_(ids), Job.status.in_(("queued", "running"))
                    )
                ).scalar_one()
            if left == 0:
                break
            time.sleep(0.1)
        wall_s = time.perf_counter() - t0
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=60)
    with factory() as s:
        rows = s.execute(
            select(Job.status, Job.started_at, Job.finished_at, Job.worker_id).where(
                Job.id.in_(ids)
            )
        ).all()
    bad = [r.status for r in rows if r.status != "succeeded"]
    if bad:
        raise SystemExit(f"jobs did not succeed: {bad}")
    span_s = (max(r.finished_at for r in rows) - min(r.started_at for r in rows)).total_seconds()
    per_job = [(r.finished_at - r.started_at).total_seconds() for r in rows]
    return {
        "jobs": n_jobs,
        "workers": n_workers,
        "span_s": span_s,
        "wall_s": wall_s,
        "jobs_per_min": 60.0 * n_jobs / span_s,
        "mean_job_s": sum(per_job) / len(per_job),
    }


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def server(url: str, workdir: Path) -> Iterator[tuple[str, str]]:
    port = free_port()
    env = {
        **os.environ,
        "MAGBIAS_DATABASE_URL": url,
        "MAGBIAS_PORT": str(port),
        "MAGBIAS_DEMO": "false",
        "MAGBIAS_LOG_LEVEL": "WARNING",
        "PYTHONPATH": str(ROOT),
    }
    cmd = [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--no-scheduler"]
    proc = subprocess.Popen(cmd, env=env, cwd=workdir, stdout=subprocess.DEVNULL)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(base + "/readyz", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit("server did not start")
            time.sleep(0.1)
        yield base, (workdir / "magbias-admin.key").read_text().strip()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def export_rates(url: str, factory, sc: int, n_samples: int) -> dict:
    out = {}
    with factory() as s:
        plan = corr.plan_correction(s, sc, None, None)
    for name, it in (
        ("in-process csv", lambda: corr_fmt.iter_corrected_csv(factory, plan)),
        (
            "in-process json",
            lambda: corr_fmt.iter_corrected_json(factory, plan, {"estimate_ids": []}),
        ),
    ):
        t = time.perf_counter()
        size = sum(len(c) for c in it())
        out[name] = (n_samples / (time.perf_counter() - t), size)
    with tempfile.TemporaryDirectory() as d, server(url, Path(d)) as (base, key):
        h = {"Authorization": f"Bearer {key}"}
        for fmt in ("csv", "json"):
            t = time.perf_counter()
            size = 0
            with httpx.stream(
                "GET",
                f"{base}/api/v1/spacecraft/{sc}/corrected",
                params={"format": fmt},
                headers=h,
                timeout=300,
            ) as r:
                r.raise_for_status()
                for chunk in r.iter_raw():
                    size += len(chunk)
            out[f"http {fmt}"] = (n_samples / (time.perf_counter() - t), size)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--database-url", default=os.environ.get("MAGBIAS_BENCH_POSTGRES_URL", DEFAULT_URL)
    )
    ap.add_argument("--jobs", type=int, default=40, help="jobs per run")
    ap.add_argument("--repeat", type=int, default=1, help="rounds of 1 worker vs 2")
    ap.add_argument("--no-export", action="store_true", help="only the job throughput")
    args = ap.parse_args()
    if not args.database_url.startswith("postgresql"):
        raise SystemExit("this benchmark runs on PostgreSQL")
    db = make_url(args.database_url).render_as_string()
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"machine: {os.cpu_count()} CPU(s), load average {load}; database: {db}")
    sim = simulate(
        SimulationSpec(
            start_unix=START,
            hours=24.0,
            step_s=1.0,
            bias_nT=(1000.0, -800.0, 600.0),
            schedule=schedule_for("earth"),
        )
    )
    config = {"estimation": {"orbit_geometry": {"reference_mean": "igrf"}}}
    with fresh_schema(args.database_url) as url:
        engine = make_engine(url)
        factory = make_sessionmaker(engine)
        try:
            sc = add_spacecraft(factory, "BENCH-1HZ", sim.tle, config)
            store_passes(factory, sc, sim.telemetry, parts=24)
            full = validate_config(config)
            print(
                "\njob throughput: each job = orbit_geometry (IGRF mean) on "
                f"{len(sim.telemetry):,} samples (1 day at 1 Hz)"
            )
            blas = os.environ.get("MAGBIAS_WORKER_BLAS_THREADS", "1 (default)")
            print(f"  BLAS threads per worker: {blas}")
            ratios: dict[str, list[float]] = {"2 workers": [], "--concurrency 2": []}
            for _ in range(args.repeat):
                one = run_workers(url, factory, sc, full, args.jobs, 1)
                two = run_workers(url, factory, sc, full, args.jobs, 2)
                pool = run_workers(url, factory, sc, full, args.jobs, 2, pool=True)
                for label, r in (("1 worker", one), ("2 workers", two), ("--concurrency 2", pool)):
                    print(
                        f"  {label:16s}: {r['jobs_per_min']:6.1f} jobs/min "
                        f"({r['jobs']} jobs in {r['span_s']:.1f} s first start to last finish; "
                        f"{r['wall_s']:.1f} s with start-up; {r['mean_job_s']:.2f} s per job)"
                    )
                ratios["2 workers"].append(two["jobs_per_min"] / one["jobs_per_min"])
                ratios["--concurrency 2"].append(pool["jobs_per_min"] / one["jobs_per_min"])
            for label, v in ratios.items():
                print(
                    f"  {label} / 1 worker, jobs/min: min {min(v):.2f}  "
                    f"median {statistics.median(v):.2f}  max {max(v):.2f}  (target >= 1.7)"
                )
            if args.no_export:
                return 0
            # export: a day at 10 Hz with an estimate covering it
            sim10 = simulate(
                SimulationSpec(
                    start_unix=START,
                    hours=24.0,
                    step_s=0.1,
                    bias_nT=(1000.0, -800.0, 600.0),
                    schedule=schedule_for("earth"),
                )
            )
            sc10 = add_spacecraft(factory, "BENCH-10HZ", sim10.tle, config)
            store_passes(factory, sc10, sim10.telemetry, parts=24)
            from calib_core import estimate

            est = estimate(
                sim10.telemetry.select(slice(0, None, 10)), [sim10.tle], validate_and_build(config)
            )
            with factory() as s:
                store_estimates(s, sc10, None, [est], alert_sigma=5.0)
                s.commit()
            n10 = len(sim10.telemetry)
            print(f"\ncorrected-data export: {n10:,} samples (1 day at 10 Hz, 24 passes)")
            for name, (rate, size) in export_rates(url, factory, sc10, n10).items():
                print(f"  {name:16s} {rate / 1e6:5.2f} M samples/s ({size / 1e6:.1f} MB)")
            load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
            print(f"\nload average at the end: {load}")
        finally:
            engine.dispose()
    return 0


def validate_and_build(config: dict):
    from app.spacecraft_config import SpacecraftConfig

    return SpacecraftConfig.model_validate(config).to_estimation_config()


if __name__ == "__main__":
    sys.exit(main())
