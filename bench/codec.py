"""Pass parsing, sample codec and export speed on a day of 10 Hz data (864,000 samples).

Usage: ``.venv/bin/python bench/codec.py [--samples N] [--repeat R]``. Prints the best of R runs
for: CSV / JSON parse rate (rows/s), encode / decode rate (MB/s of raw float64 columns, i.e.
32 bytes per sample for time + bx, by, bz), bytes per stored sample, content-hash rate, and
the export rate of the corrected-data writers (samples/s).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from app.storage.codec import content_hash, decode_telemetry, describe_blob, encode_telemetry
from app.telemetry_io import iter_samples_csv, iter_samples_json, parse_pass, write_pass_csv
from calib_core import Telemetry

T0 = 1_773_964_800.0  # 2026-03-20T00:00:00Z


def realistic_day(n: int, seed: int = 1) -> Telemetry:
    """Orbit-like field (20-40 uT sinusoids at the ~5,900 s period), 10 nT noise, 3 decimals."""
    rng = np.random.default_rng(seed)
    t_rel = np.arange(n) * 0.1
    w = 2 * np.pi / 5900.0
    b = np.stack(
        [
            30000 * np.sin(w * t_rel) + 4000 * np.sin(2 * w * t_rel + 0.3),
            20000 * np.cos(w * t_rel + 1.0) + 2500 * np.cos(3 * w * t_rel),
            38000 * np.sin(w * t_rel + 2.0) + 1500 * np.sin(2 * w * t_rel),
        ],
        axis=1,
    )
    b = np.round(b + rng.normal(0, 10.0, (n, 3)), 3)
    mode = np.where((t_rel // 3600) % 6 == 5, "sun", "earth")
    return Telemetry(time_unix=np.round(T0 + t_rel, 1), b_nT=b, mode=mode, mtq=rng.random(n) < 0.01)


def best(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=864_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    n, r = args.samples, args.repeat
    tm = realistic_day(n)
    csv_body = write_pass_csv(tm)
    json_body = json.dumps(
        {
            "time": [s for s in csv_body.decode().split("\n")[1:-1] for s in [s.split(",", 1)[0]]],
            "bx": tm.b_nT[:, 0].tolist(),
            "by": tm.b_nT[:, 1].tolist(),
            "bz": tm.b_nT[:, 2].tolist(),
            "mode": tm.mode.tolist(),
            "mtq": tm.mtq.astype(int).tolist() if tm.mtq is not None else [],
        }
    ).encode()
    raw_mb = n * 32 / 1e6
    print(
        f"samples: {n:,} (10 Hz day), CSV {len(csv_body) / 1e6:.1f} MB, "
        f"JSON {len(json_body) / 1e6:.1f} MB"
    )

    parse_pass(csv_body[:20000].rsplit(b"\n", 1)[0] + b"\n", "text/csv")  # warm-up
    dt, parsed = best(lambda: parse_pass(csv_body, "text/csv"), r)
    assert parsed.equals(tm)
    print(f"parse CSV  : {dt * 1e3:7.1f} ms  {n / dt / 1e6:6.2f} M rows/s")
    dt, parsed_j = best(lambda: parse_pass(json_body, "application/json"), r)
    assert parsed_j.equals(tm)
    print(f"parse JSON : {dt * 1e3:7.1f} ms  {n / dt / 1e6:6.2f} M rows/s")

    dt, blob = best(lambda: encode_telemetry(parsed), r)
    print(
        f"encode     : {dt * 1e3:7.1f} ms  {raw_mb / dt:7.1f} MB/s  "
        f"{len(blob) / n:.2f} bytes/sample ({len(blob) / 1e6:.2f} MB)"
    )
    dt, back = best(lambda: decode_telemetry(blob), r)
    assert back.equals(parsed)
    print(f"decode     : {dt * 1e3:7.1f} ms  {raw_mb / dt:7.1f} MB/s")
    for e in describe_blob(blob):
        print(
            f"    {e['name']:<6} codec {e['codec']} decimals {e['decimals']} order "
            f"{e['order']} planes {e['planes']}: {e['stored_bytes'] / n:.3f} bytes/sample"
        )
    dt, _ = best(lambda: content_hash(parsed), r)
    print(f"hash       : {dt * 1e3:7.1f} ms  {n / dt / 1e6:6.2f} M samples/s")

    dt, out = best(lambda: b"".join(iter_samples_csv(parsed.time_unix, parsed.b_nT)), r)
    print(
        f"export CSV : {dt * 1e3:7.1f} ms  {n / dt / 1e6:6.2f} M samples/s "
        f"({len(out) / 1e6:.1f} MB)"
    )
    dt, out = best(lambda: b"".join(iter_samples_json(parsed.time_unix, parsed.b_nT)), r)
    print(
        f"export JSON: {dt * 1e3:7.1f} ms  {n / dt / 1e6:6.2f} M samples/s "
        f"({len(out) / 1e6:.1f} MB)"
    )
    dt, _ = best(lambda: write_pass_csv(parsed), r)
    print(f"write pass : {dt * 1e3:7.1f} ms  {n / dt / 1e6:6.2f} M samples/s")


if __name__ == "__main__":
    main()
