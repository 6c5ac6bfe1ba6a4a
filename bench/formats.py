"""Parquet and CDF export of a day of 10 Hz data (864,000 samples): samples/s and peak memory.

Usage: ``.venv/bin/python -m bench.formats [--samples N] [--passes P] [--repeat R]``. The day is
stored as P passes in a fresh SQLite database with one accepted estimate; each product is then
written R times from the store (decode, correct, write), printing min/median/max samples/s and
the peak traced Python memory (tracemalloc) of one run, for the day and for half of it (the peak
must not grow with the span).
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

from app.db.migrate import upgrade_head
from app.db.models import Spacecraft
from app.db.session import make_engine, make_sessionmaker, write_session
from app.products.http import meta_for, write_product
from app.services import corrected as corr
from app.services import passes as pass_svc
from app.storage.codec import content_hash, encode_telemetry
from bench.codec import T0, realistic_day
from tests.test_bias_factory import make_result, store


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=864_000)
    ap.add_argument("--passes", type=int, default=16)
    ap.add_argument("--repeat", type=int, default=4)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        url = f"sqlite:///{tmp}/bench.db"
        upgrade_head(url)
        engine = make_engine(url)
        factory = make_sessionmaker(engine)
        with write_session(factory) as s:
            sc = Spacecraft(name="BENCH", norad_id=1, config={"sensor_range_nT": 65000.0})
            s.add(sc)
            s.commit()
            sc_id = sc.id
        day = realistic_day(args.samples)
        per = args.samples // args.passes
        for k in range(args.passes):
            part = day.select(slice(k * per, (k + 1) * per))
            prepared = pass_svc.PreparedPass(part, encode_telemetry(part), content_hash(part))
            pass_svc.store_pass(factory, sc_id, prepared)
        with write_session(factory) as s:
            store(s, sc_id, make_result(valid_from=T0, valid_to=T0 + 86400.0))
        span_end = float(day.time_unix[per * args.passes - 1])
        for fmt in ("parquet", "cdf"):
            for label, to in (("half day", T0 + (span_end - T0) / 2), ("day", span_end)):
                with factory() as s:
                    plan = corr.plan_correction(s, sc_id, None, to)
                    meta = meta_for(s, plan)
                rates = []
                peak = 0
                n = 0
                out = Path(tmp) / f"out.{fmt}"
                for r in range(args.repeat):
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
                size = out.stat().st_size
                if not rates:
                    rates = [float("nan")]
                print(
                    f"{fmt:8s} {label:9s} {n:>9,d} samples  samples/s min {min(rates):,.0f} "
                    f"median {statistics.median(rates):,.0f} max {max(rates):,.0f}  "
                    f"peak {peak / 2**20:.1f} MiB  file {size / 2**20:.1f} MiB"
                )
        engine.dispose()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
