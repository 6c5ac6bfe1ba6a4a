"""Formats: Parquet and CDF export and HAPI data of a day of 10 Hz data (864,000 samples),
and ``GET /series`` over a year of daily passes.

Usage: ``.venv/bin/python -m bench.formats [--samples N] [--passes P] [--repeat R]
[--only exports,hapi,series] [--series-days D] [--series-pass-samples S]``. The day is stored
as P passes in a fresh SQLite database with one accepted estimate.

- exports: each product written R times from the store (decode, correct, write): min/median/max
  samples/s and the peak traced Python memory (tracemalloc) of one run, for the day and for
  half of it (the peak must not grow with the span); beside each run, reading and correcting
  the same samples without writing (the reference the rate is compared with);
- hapi: ``/hapi/data`` of the day's ``mag_corrected`` in binary and csv through the ASGI app
  (the whole response read): min/median/max samples/s and MB/s;
- series: D daily passes of S samples at 10 Hz (a ground contact each day; default a year of
  10-minute contacts, 2.19 million samples) and ``GET /series?buckets=1000`` over the year,
  raw and corrected, R times each: min/median/max ms per request (target <= 200 ms), each
  beside a ``/healthz`` request (ratio series / healthz).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tracemalloc
from dataclasses import replace
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy.orm import Session, sessionmaker

from app.db.migrate import upgrade_head
from app.db.models import Spacecraft
from app.db.session import make_engine, make_sessionmaker, write_session
from app.main import create_app
from app.products.common import product_chunks
from app.products.http import meta_for, write_product
from app.services import corrected as corr
from app.services import passes as pass_svc
from app.services.auth import create_key
from app.settings import Settings
from app.storage.codec import content_hash, encode_telemetry
from bench.codec import T0, realistic_day
from tests.helpers.estimates import make_result, store


def _stats(values: list[float]) -> str:
    return f"min {min(values):,.0f} median {statistics.median(values):,.0f} max {max(values):,.0f}"


def _stats_f(values: list[float]) -> str:
    return f"min {min(values):.2f} median {statistics.median(values):.2f} max {max(values):.2f}"


def _spacecraft(factory: sessionmaker[Session], name: str) -> int:
    with write_session(factory) as s:
        sc = Spacecraft(name=name, norad_id=1, config={"sensor_range_nT": 65000.0})
        s.add(sc)
        s.commit()
        return int(sc.id)


def _store(factory: sessionmaker[Session], sc_id: int, part: Any) -> None:
    prepared = pass_svc.PreparedPass(part, encode_telemetry(part), content_hash(part))
    pass_svc.store_pass(factory, sc_id, prepared)


def _exports(
    factory: sessionmaker[Session], sc_id: int, span_end: float, tmp: str, repeat: int
) -> None:
    for fmt in ("parquet", "cdf"):
        for label, to in (("half day", T0 + (span_end - T0) / 2), ("day", span_end)):
            with factory() as s:
                plan = corr.plan_correction(s, sc_id, None, to)
                meta = meta_for(s, plan)
            rates, ref = [], []
            peak = 0
            n = 0
            out = Path(tmp) / f"out.{fmt}"
            for r in range(repeat):
                if r == 0:
                    tracemalloc.start()
                t0 = time.perf_counter()
                n = write_product(fmt, out, factory, plan, meta)  # type: ignore[arg-type]
                dt = time.perf_counter() - t0
                if r == 0:
                    _, peak = tracemalloc.get_traced_memory()
                    tracemalloc.stop()
                else:
                    rates.append(n / dt)
                    t0 = time.perf_counter()
                    m = sum(c[0].shape[0] for c in product_chunks(factory, plan))
                    ref.append(m / (time.perf_counter() - t0))
            size = out.stat().st_size
            if not rates:
                rates = [float("nan")]
            if not ref:
                ref = [float("nan")]
            print(
                f"{fmt:8s} {label:9s} {n:>9,d} samples  samples/s {_stats(rates)}  "
                f"peak {peak / 2**20:.1f} MiB  file {size / 2**20:.1f} MiB  "
                f"(read + correct alone beside it: samples/s {_stats(ref)}, "
                f"writing at {statistics.median(rates) / statistics.median(ref):.2f} of it)"
            )


def _hapi(client: TestClient, key: str, name: str, span_end: float, n: int, repeat: int) -> None:
    stop = time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(span_end + 1)) + ".000Z"
    for fmt in ("binary", "csv"):
        rates, mbs = [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            r = client.get(
                f"/hapi/data?dataset={name}/mag_corrected&start=2026-03-20T00:00:00Z"
                f"&stop={stop}&format={fmt}",
                headers={"Authorization": f"Bearer {key}"},
            )
            dt = time.perf_counter() - t0
            assert r.status_code == 200, r.text
            rates.append(n / dt)
            mbs.append(len(r.content) / dt / 1e6)
        print(
            f"hapi {fmt:6s} {n:>9,d} samples  samples/s {_stats(rates)}  "
            f"MB/s median {statistics.median(mbs):,.1f}  body {len(r.content) / 2**20:.1f} MiB"
        )


def _series(
    client: TestClient, key: str, factory: sessionmaker[Session], days: int, per: int, repeat: int
) -> None:
    sc_id = _spacecraft(factory, "BENCH-YEAR")
    contact = realistic_day(per, seed=3)
    for d in range(days):
        _store(factory, sc_id, replace(contact, time_unix=contact.time_unix + d * 86400.0))
    with write_session(factory) as s:
        store(s, sc_id, make_result(valid_from=T0, valid_to=T0 + days * 86400.0))
    end = T0 + days * 86400.0
    for quantity in ("raw", "corrected"):
        ms, ref, ratio = [], [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            h = client.get("/healthz")
            ref.append((time.perf_counter() - t0) * 1000.0)
            assert h.status_code == 200, h.text
            t0 = time.perf_counter()
            r = client.get(
                f"/api/v1/spacecraft/{sc_id}/series",
                params={"quantity": quantity, "from": T0, "to": end, "buckets": 1000},
                headers={"Authorization": f"Bearer {key}"},
            )
            ms.append((time.perf_counter() - t0) * 1000.0)
            ratio.append(ms[-1] / ref[-1])
            assert r.status_code == 200, r.text
        filled = sum(b["count"] > 0 for b in r.json()["buckets"])
        print(
            f"series {quantity:9s} {days} daily passes x {per:,d} = {days * per:,d} samples, "
            f"1000 buckets ({filled} with data)  ms/request {_stats(ms)}  "
            f"(/healthz beside it: ms {_stats_f(ref)}, ratio {_stats(ratio)})"
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=864_000)
    ap.add_argument("--passes", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--only", default="exports,hapi,series")
    ap.add_argument("--series-days", type=int, default=365)
    ap.add_argument("--series-pass-samples", type=int, default=6000)
    args = ap.parse_args()
    only = set(args.only.split(","))
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade_head(url)
        engine = make_engine(url)
        factory = make_sessionmaker(engine)
        sc_id = _spacecraft(factory, "BENCH")
        day = realistic_day(args.samples)
        per = args.samples // args.passes
        for k in range(args.passes):
            _store(factory, sc_id, day.select(slice(k * per, (k + 1) * per)))
        with write_session(factory) as s:
            store(s, sc_id, make_result(valid_from=T0, valid_to=T0 + 86400.0))
        span_end = float(day.time_unix[per * args.passes - 1])
        if "exports" in only:
            _exports(factory, sc_id, span_end, tmp, args.repeat)
        app = create_app(Settings(database_url=url, demo=False))
        with TestClient(app) as client, factory() as s:
            key = create_key(s, name="bench", role="viewer")[1]
            if "hapi" in only:
                _hapi(client, key, "BENCH", span_end, per * args.passes, args.repeat)
            if "series" in only:
                _series(
                    client, key, factory, args.series_days, args.series_pass_samples, args.repeat
                )
        engine.dispose()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
