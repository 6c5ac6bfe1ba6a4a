"""Peak memory of parsing one upload, per format, as a multiple of the body.

For a 10 Hz day (864,000 rows: ISO times, bx/by/bz with 3 decimals, earth/sun modes, mtq) in
each format (CSV, columnar JSON, NPZ as ``numpy.savez`` and ``savez_compressed``, Parquet), and
for a bomb of each format:

- CSV: the densest valid-looking body, 5,000,000 rows of ``i,0,0,0,e,0`` (CSV has no
  compression; ``Content-Encoding`` is not accepted, so this is the most rows per byte), and
  the same with its last row a field short (``csv-bomb-invalid``: the fast path reads it to
  the end and refuses it, the CSV precise pass reads it again and answers 422 at that row);
- JSON: five columns of 2,000,000 three-character numbers ``0.0`` (the most Python objects
  per byte while a column is decoded);
- NPZ: a zip bomb, four members of 64 Mi float64 zeros (2 GiB) deflated to about 2 MB;
- Parquet: 50,000,000 declared rows of constant columns (a few MB of pages, 2 GB decoded);
- and the same two bombs under the limits (``npz-bomb-8m``, ``parquet-bomb-8m``: 8,000,000
  rows, about 300 MB decoded), which are decoded in full and then refused (422: the times are
  not increasing).

Each parse runs ``app.telemetry_io.parse_pass`` with the default limits (10,000,000 rows,
512 MiB decoded) in a fresh Python process: the peak resident set is reset once the body is
read (``/proc/self/clear_refs``), and the figure is the peak during the parse minus the
resident set before it (numpy, Arrow and Python allocations alike). Repeated ``--repeat``
times (default 3); min/median/max are printed, as MB, as multiples of the body, and as
multiples of the bound's base, with the bound and PASS/FAIL for the largest run.

The bound (``BOUND``, docs/telemetry.md "Memory per upload"): the peak on top of the body is at
most 3x the body; for NPZ and Parquet (compressed formats) 3x the larger of the body and the
declared decoded size, which the reader reports before decompressing anything and which the
decode limit (512 MiB by default) caps, so at most 3x that limit whatever the body.

By default the process first runs ``app.telemetry_io.warm_up()``, as the server does at start
(``magbias serve``, each process of ``--workers N``): a small pass of every format, which pays
the one-time costs of a first parse in a process (library code paged in, Arrow's pools, the
Parquet reader's and zlib's buffers: up to about 35 MB, most for Parquet). The figure is then
this upload's own memory. ``--cold`` skips it and measures the first parse of a fresh process,
which a server never runs an upload as; it is printed against the same bound for reference.

    python bench/upload_memory.py [--repeat 3] [--only csv-day,npz-bomb,...] [--cold]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

T0 = 1_773_964_800.0
DAY_ROWS = 864_000

_CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[3])
from app.telemetry_io import parse_pass, warm_up, PassTooLarge, PassValidationError
from app.telemetry_io import checks

declared = []  # the declared decoded size a compressed body reports before it is decoded
_decoded = checks.Options.decoded
def _record(self, nbytes):
    declared.append(nbytes)
    _decoded(self, nbytes)
checks.Options.decoded = _record

def rss_kib(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field):
                return int(line.split()[1])
    raise RuntimeError(field)

if sys.argv[4] == "warm":
    warm_up()  # what the server runs at start: a small pass of every format
    declared.clear()
with open(sys.argv[1], "rb") as f:
    body = f.read()
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
before = rss_kib("VmRSS:")
t0 = time.perf_counter()
try:
    tm = parse_pass(body, sys.argv[2])
    outcome = f"ok {len(tm)} rows"
except PassTooLarge as e:
    outcome = f"413 {e}"
except PassValidationError as e:
    outcome = f"422 {e}"
seconds = time.perf_counter() - t0
peak = rss_kib("VmHWM:")
print(json.dumps({"peak_bytes": (peak - before) * 1024, "seconds": seconds, "outcome": outcome,
                  "decoded_bytes": max(declared, default=0)}))
"""


# --------------------------------------------------------------------------------------------
# bodies


def _day_columns(n: int = DAY_ROWS) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(1)
    t = T0 + 0.1 * np.arange(n)
    phase = 2 * np.pi * t / 5_900.0
    b = np.column_stack(
        [30_000 * np.cos(phase), 20_000 * np.sin(phase), 25_000 * np.cos(2 * phase)]
    )
    b = np.round(b + rng.normal(0, 10, (n, 3)), 3)
    return {
        "time": t,
        "bx": b[:, 0],
        "by": b[:, 1],
        "bz": b[:, 2],
        "mode": np.where((np.arange(n) // 36_000) % 2 == 0, "earth", "sun"),
        "mtq": (rng.random(n) < 0.01).astype(np.int8),
    }


def _day_telemetry(n: int = DAY_ROWS) -> object:
    from calib_core import Telemetry

    c = _day_columns(n)
    return Telemetry(
        time_unix=c["time"],
        b_nT=np.column_stack([c["bx"], c["by"], c["bz"]]),
        mode=c["mode"],
        mtq=c["mtq"].astype(bool),
    )


def csv_day(n: int = DAY_ROWS) -> bytes:
    from app.telemetry_io import write_pass_csv

    return write_pass_csv(_day_telemetry(n))  # type: ignore[arg-type]


def json_day(n: int = DAY_ROWS) -> bytes:
    from calib_core import unix_to_iso_array

    c = _day_columns(n)
    doc = {
        "time": unix_to_iso_array(c["time"]).tolist(),
        **{k: c[k].tolist() for k in ("bx", "by", "bz", "mode", "mtq")},
    }
    return json.dumps(doc, separators=(",", ":")).encode()


def npz_day(compressed: bool = False, n: int = DAY_ROWS) -> bytes:
    c = _day_columns(n)
    c["time"] = (c["time"] * 1e9).astype("int64").astype("datetime64[ns]")
    buf = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buf, **c)
    return buf.getvalue()


def parquet_day(n: int = DAY_ROWS) -> bytes:
    c = _day_columns(n)
    table = pa.table({k: pa.array(v) for k, v in c.items()})
    out = io.BytesIO()
    pq.write_table(table, out)
    return out.getvalue()


def csv_bomb() -> bytes:
    n = 5_000_000
    lines = np.char.add(np.arange(n).astype(str), ",0,0,0,e,0\n")
    return b"time,bx,by,bz,mode,mtq\n" + "".join(lines.tolist()).encode()


def csv_bomb_invalid() -> bytes:
    """The CSV bomb with its last row one field short: the fast path refuses it, and the
    precise pass reads every row before it finds the error."""
    return csv_bomb()[: -len(b",0\n")] + b"\n"


def json_bomb() -> bytes:
    n = 2_000_000
    zeros = "[" + ",".join(["0.0"] * n) + "]"
    parts = [f'"{k}":{zeros}' for k in ("time", "bx", "by", "bz", "mtq")]
    return ("{" + ",".join(parts) + ',"mode":[]}').encode()


def npz_bomb(n: int = 64 << 20) -> bytes:
    """Deflated float64 zeros, ``n`` a member (64 Mi: 512 MiB), and a ``mode`` of one label
    (of ``n`` labels when ``n`` is under the row limit, so that the pass is decoded)."""
    buf = io.BytesIO()
    chunk = bytes(16 << 20)
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=9) as zf:
        for name in ("time", "bx", "by", "bz"):
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fp:
                header = {"descr": "<f8", "fortran_order": False, "shape": (n,)}
                np.lib.format.write_array_header_1_0(fp, header)  # type: ignore[arg-type]
                for lo in range(0, n * 8, len(chunk)):
                    fp.write(chunk[: n * 8 - lo])
        with zf.open("mode.npy", "w") as fp:
            mode = np.full(n if n <= 10_000_000 else 1, "e")
            np.lib.format.write_array(fp, mode)  # type: ignore[arg-type]
    return buf.getvalue()


def parquet_bomb(groups: int = 50) -> bytes:
    rows = 1_000_000
    table = pa.table(
        {
            "time": pa.array(np.zeros(rows)),
            "bx": pa.array(np.zeros(rows)),
            "by": pa.array(np.zeros(rows)),
            "bz": pa.array(np.zeros(rows)),
            "mode": pa.array(["e"] * rows),
        }
    )
    out = io.BytesIO()
    with pq.ParquetWriter(out, table.schema) as w:
        for _ in range(groups):
            w.write_table(table)
    return out.getvalue()


CASES: dict[str, tuple[Callable[[], bytes], str]] = {
    "csv-day": (csv_day, "text/csv"),
    "json-day": (json_day, "application/json"),
    "npz-day": (npz_day, "application/x-npz"),
    "npz-compressed-day": (lambda: npz_day(compressed=True), "application/x-npz"),
    "parquet-day": (parquet_day, "application/vnd.apache.parquet"),
    "csv-bomb": (csv_bomb, "text/csv"),
    "csv-bomb-invalid": (csv_bomb_invalid, "text/csv"),
    "json-bomb": (json_bomb, "application/json"),
    "npz-bomb": (npz_bomb, "application/x-npz"),
    "parquet-bomb": (parquet_bomb, "application/vnd.apache.parquet"),
    # under the limits (8,000,000 rows, about 300 MB decoded): decoded in full, then 422
    # (the times are not increasing); the bound is then the decoded size's
    "npz-bomb-8m": (lambda: npz_bomb(8_000_000), "application/x-npz"),
    "parquet-bomb-8m": (lambda: parquet_bomb(8), "application/vnd.apache.parquet"),
}


#: The stated bound: peak memory of a parse on top of the body, at most this multiple of the
#: body, and for a compressed format (NPZ, Parquet) of the larger of the body and the declared
#: decoded size (which the decode limit caps before anything is decompressed).
BOUND = 3.0
COMPRESSED = ("application/x-npz", "application/vnd.apache.parquet")


def bound_bytes(content_type: str, body_bytes: int, decoded_bytes: int) -> float:
    """The bound (module docstring) of one parse."""
    if content_type in COMPRESSED:
        return BOUND * max(body_bytes, decoded_bytes)
    return BOUND * body_bytes


def measure(path: str, content_type: str, cold: bool = False) -> dict[str, object]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, path, content_type, str(ROOT), "" if cold else "warm"],
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, "OMP_NUM_THREADS": "2"},
    )
    result: dict[str, object] = json.loads(out.stdout)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated case names")
    ap.add_argument("--cold", action="store_true", help="no small parse first (module docstring)")
    args = ap.parse_args()
    names = [n for n in args.only.split(",") if n] or list(CASES)
    print(
        f"{'case':<20} {'body MB':>9} {'decoded MB':>10} {'peak MB min/med/max':>20} "
        f"{'x body min/med/max':>19} {'x base':>6} {'bound MB':>9} {'check':>5}  outcome"
    )
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            make, ctype = CASES[name]
            body = make()
            path = str(Path(tmp) / name)
            Path(path).write_bytes(body)
            size = len(body)
            del body
            runs = [measure(path, ctype, args.cold) for _ in range(args.repeat)]
            peaks = sorted(float(r["peak_bytes"]) for r in runs)  # type: ignore[arg-type]
            decoded = max(int(r["decoded_bytes"]) for r in runs)  # type: ignore[call-overload]
            bound = bound_bytes(ctype, size, decoded)
            ok = peaks[-1] <= bound
            failed += [] if ok else [name]
            mb = [p / 1e6 for p in (peaks[0], statistics.median(peaks), peaks[-1])]
            ratio = [p / size for p in (peaks[0], statistics.median(peaks), peaks[-1])]
            outcome = str(runs[0]["outcome"])
            outcome = outcome if len(outcome) < 70 else outcome[:67] + "..."
            print(
                f"{name:<20} {size / 1e6:>9.2f} {decoded / 1e6:>10.2f} "
                f"{'/'.join(f'{v:.0f}' for v in mb):>20} "
                f"{'/'.join(f'{v:.2f}' for v in ratio):>19} {peaks[-1] * BOUND / bound:>6.2f} "
                f"{bound / 1e6:>9.0f} "
                f"{'PASS' if ok else 'FAIL':>5}  {outcome}",
                flush=True,
            )
    print(
        f"bound: the largest peak <= {BOUND:g}x the body (NPZ, Parquet: {BOUND:g}x the larger of "
        "the body and the declared decoded size); "
        + ("all PASS" if not failed else f"FAIL: {', '.join(failed)}")
        + (" (--cold: the first parse of a fresh process, without warm_up)" if args.cold else "")
    )


if __name__ == "__main__":
    main()
