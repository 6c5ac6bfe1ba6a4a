"""End-to-end ingest benchmark: one day of 10 Hz samples (864,000 CSV rows) uploaded over HTTP.

Starts ``magbias serve`` in a subprocess (a temporary SQLite file by default, or
``--database-url``), creates a spacecraft and an operator key, generates realistic samples
(orbit-like field of 20,000-40,000 nT amplitude, 10 nT noise, 3 decimals, earth/sun modes,
a few magnetorquer flags), uploads them in one POST and prints:

- samples/s end to end (from the first byte sent to the answer received),
- stored bytes per sample (the compressed blob, from the answer's ``stored_bytes``),
- ratios measured side by side in each round (min / median / max over the rounds): a new CSV
  upload over HTTP to pyarrow's parse of the same CSV alone (``pyarrow.csv.read_csv``, in this
  process, just before), the same for the same samples as Parquet (``pyarrow.parquet
  .read_table``), and an identical re-upload of the same bytes to the new upload,
- the CPU seconds of each new upload in the server process (``/proc``) beside those of
  pyarrow's parse (all its threads, in this process): the bound of a 2-core machine,
- the in-process cost of each service step (parse, encode, hash) for the same body.

Targets: >= 500,000 samples/s, <= 16 bytes/sample; CSV and Parquet <= 3x pyarrow; identical
re-upload <= 0.2x a new upload.

    python bench/ingest.py [--rows 864000] [--repeat 5] [--database-url postgresql+psycopg://...]
    python bench/ingest.py --parse-rounds 5   # the parse alone, in process, against pyarrow
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from calib_core import iso_to_unix, unix_to_iso_array

ROOT = Path(__file__).resolve().parent.parent
_CLI = (sys.executable, "-m", "app.cli")
TLE = [
    "1 25544U 98067A   08264.51782528 -.00002182  00000-0 -11606-4 0  2927",
    "2 25544  51.6416 247.4627 0006703 130.5360 325.0288 15.72125391563537",
]


def day_csv(rows: int, seed: int = 1) -> bytes:
    """``rows`` samples at 10 Hz from 2026-03-20T00:00Z as CSV (time,bx,by,bz,mode,mtq)."""
    sink = pa.BufferOutputStream()
    pacsv.write_csv(day_table(rows, seed), sink, pacsv.WriteOptions(quoting_style="none"))
    return sink.getvalue().to_pybytes()


def day_parquet(rows: int, seed: int = 1) -> bytes:
    """The samples of :func:`day_csv` as Parquet (pyarrow's defaults: snappy, dictionaries)."""
    sink = pa.BufferOutputStream()
    pq.write_table(day_table(rows, seed), sink)
    return sink.getvalue().to_pybytes()


def day_table(rows: int, seed: int = 1) -> pa.Table:
    """The columns of :func:`day_csv` (time as ISO 8601 strings)."""
    rng = np.random.default_rng(seed)
    t = iso_to_unix("2026-03-20T00:00:00Z") + 0.1 * np.arange(rows)
    ph = 2 * np.pi * (t - t[0]) / 5900.0
    b = np.stack(
        [
            22000 * np.cos(ph) + 1500 * np.cos(3 * ph + 0.3) + 1000,
            9000 * np.sin(2 * ph) - 800,
            38000 * np.sin(ph) + 2000 * np.sin(2 * ph + 1.0) + 600,
        ],
        axis=1,
    ) + rng.normal(0, 10, (rows, 3))
    b = np.round(b, 3)
    mode = np.where((t - t[0]) % 43200 < 36000, "earth", "sun")
    mtq = (rng.random(rows) < 0.01).astype(np.int8)
    table = pa.table(
        {
            "time": pa.array(unix_to_iso_array(t).astype(object)),
            "bx": b[:, 0],
            "by": b[:, 1],
            "bz": b[:, 2],
            "mode": pa.array(mode.astype(object)),
            "mtq": mtq,
        }
    )
    return table


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _request(
    conn: http.client.HTTPConnection, method: str, path: str, body: bytes | None, headers: dict
) -> tuple[int, bytes]:
    conn.request(method, path, body=body, headers=headers)
    resp = conn.getresponse()
    return resp.status, resp.read()


def _profile(body: bytes) -> None:
    from app.storage.codec import content_hash, encode_telemetry
    from app.telemetry_io import parse_pass

    t0 = time.perf_counter()
    tm = parse_pass(body, "text/csv")
    t1 = time.perf_counter()
    blob = encode_telemetry(tm)
    t2 = time.perf_counter()
    content_hash(tm)
    t3 = time.perf_counter()
    print(
        f"in-process steps for {len(tm):,} samples: parse {t1 - t0:.3f} s, "
        f"encode {t2 - t1:.3f} s ({len(blob) / len(tm):.2f} B/sample), hash {t3 - t2:.3f} s"
    )


def _parse_rounds(body: bytes, parquet: bytes, rounds: int) -> None:
    """The parse alone (``parse_pass``, in this process) side by side with pyarrow's read of
    the same CSV and Parquet bytes, ``rounds`` times: min / median / max of the ratios."""
    from app.telemetry_io import parse_pass

    parse_pass(body[: body.find(b"\n", 100_000) + 1], "text/csv")  # first-use costs
    csv_r, pq_r = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        pacsv.read_csv(pa.BufferReader(body))
        t1 = time.perf_counter()
        parse_pass(body, "text/csv")
        t2 = time.perf_counter()
        pq.read_table(pa.BufferReader(parquet))
        t3 = time.perf_counter()
        parse_pass(parquet, "application/vnd.apache.parquet")
        t4 = time.perf_counter()
        csv_r.append((t2 - t1) / (t1 - t0))
        pq_r.append((t4 - t3) / (t3 - t2))
    for label, r in (("CSV", csv_r), ("Parquet", pq_r)):
        print(
            f"RATIO parse alone / pyarrow, {label}: min {min(r):.2f} median {_mid(r):.2f} "
            f"max {max(r):.2f}"
        )


def _mid(xs: list[float]) -> float:
    return sorted(xs)[len(xs) // 2]


def _server_cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/<pid>/stat, 10 ms ticks)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _upload(
    conn: http.client.HTTPConnection,
    jh: dict,
    key: str,
    body: bytes,
    ctype: str,
    rows: int,
    server_pid: int,
) -> tuple[float, float, int, float]:
    """A new spacecraft, a new upload of ``body`` (201) and an identical re-upload (200):
    (seconds new, seconds again, stored bytes, server CPU seconds of the new upload)."""
    sc = {"name": f"BENCH-{os.getpid()}-{time.time_ns()}", "norad_id": 25544, "tle": TLE}
    st, raw = _request(conn, "POST", "/api/v1/spacecraft", json.dumps(sc).encode(), jh)
    assert st == 201, raw
    url = f"/api/v1/spacecraft/{json.loads(raw)['id']}/passes"
    op = {"Authorization": f"Bearer {key}", "Content-Type": ctype}
    cpu0 = _server_cpu_s(server_pid)
    t0 = time.perf_counter()
    st, raw = _request(conn, "POST", url, body, op)
    new_s = time.perf_counter() - t0
    cpu_s = _server_cpu_s(server_pid) - cpu0
    assert st == 201, raw[:2000]
    p = json.loads(raw)
    assert p["samples"] == rows
    t0 = time.perf_counter()
    st, again = _request(conn, "POST", url, body, op)
    again_s = time.perf_counter() - t0
    assert st == 200 and json.loads(again) == p, again[:2000]
    return new_s, again_s, int(p["stored_bytes"]), cpu_s


def _rounds(
    conn: http.client.HTTPConnection,
    jh: dict,
    key: str,
    body: bytes,
    parquet: bytes,
    rows: int,
    repeat: int,
    server_pid: int,
) -> list[dict[str, float]]:
    """Per round, side by side: pyarrow's CSV parse, the CSV uploads, pyarrow's Parquet read,
    the Parquet uploads (seconds; ``*_cpu``: CPU seconds of pyarrow's parse, in this process,
    and of the server for the new upload)."""
    out = []
    pq_type = "application/vnd.apache.parquet"
    for i in range(repeat):
        r: dict[str, float] = {}
        for name, data, ctype, read in (
            ("csv", body, "text/csv", lambda b: pacsv.read_csv(pa.BufferReader(b))),
            ("pq", parquet, pq_type, lambda b: pq.read_table(pa.BufferReader(b))),
        ):
            c0, t0 = time.process_time(), time.perf_counter()
            read(data)
            r[f"pa_{name}"] = time.perf_counter() - t0
            r[f"pa_{name}_cpu"] = time.process_time() - c0
            new_s, again_s, stored, cpu_s = _upload(conn, jh, key, data, ctype, rows, server_pid)
            r[name], r[f"{name}_again"], r[f"{name}_cpu"] = new_s, again_s, cpu_s
            if name == "csv":
                r["stored"] = stored
        print(
            f"round {i + 1}: CSV {r['csv']:.3f} s ({rows / r['csv']:,.0f} samples/s; pyarrow "
            f"{r['pa_csv']:.3f} s; identical again {r['csv_again']:.3f} s), Parquet "
            f"{r['pq']:.3f} s (pyarrow {r['pa_pq']:.3f} s; again {r['pq_again']:.3f} s), "
            f"stored {r['stored'] / rows:.2f} B/sample"
        )
        out.append(r)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=864_000)
    ap.add_argument("--database-url", default=None, help="default: a temporary SQLite file")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (each to new spacecraft)")
    ap.add_argument("--no-profile", action="store_true", help="skip the in-process step timing")
    ap.add_argument(
        "--parse-rounds", type=int, default=0, help="only the parse alone vs pyarrow, K rounds"
    )
    args = ap.parse_args()

    t = time.perf_counter()
    body = day_csv(args.rows)
    parquet = day_parquet(args.rows)
    print(
        f"generated {args.rows:,} rows, {len(body) / 1e6:.1f} MB CSV "
        f"in {time.perf_counter() - t:.1f} s"
    )
    if args.parse_rounds:
        _parse_rounds(body, parquet, args.parse_rounds)
        return 0

    with tempfile.TemporaryDirectory(prefix="magbias-bench-") as tmp:
        url = args.database_url or f"sqlite:///{Path(tmp) / 'bench.db'}"
        port = _free_port()
        env = {
            **os.environ,
            "MAGBIAS_DATABASE_URL": url,
            "MAGBIAS_PORT": str(port),
            "MAGBIAS_LOG_LEVEL": "INFO",
            "MAGBIAS_DEMO": "false",
            "MAGBIAS_MAX_UPLOAD_BYTES": str(max(len(body) * 2, 1 << 20)),
        }
        proc = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--no-worker", "--no-scheduler"],
            cwd=tmp,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=(Path(tmp) / "serve.err").open("wb"),
        )
        try:
            deadline = time.monotonic() + 60
            while True:
                if proc.poll() is not None:
                    err = (Path(tmp) / "serve.err").read_text()[-2000:]
                    raise SystemExit(f"server exited: {err}")
                try:
                    c = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
                    if _request(c, "GET", "/readyz", None, {})[0] == 200:
                        break
                except OSError:
                    pass
                if time.monotonic() > deadline:
                    raise SystemExit("server did not become ready")
                time.sleep(0.1)
            # an admin key of our own (the database may already have its bootstrap key)
            made = subprocess.run(
                [*_CLI, "apikey", "create", "--name", "bench-admin", "--role", "admin"],
                env=env,
                capture_output=True,
                text=True,
                check=True,
            )
            admin = made.stdout.strip().splitlines()[-1]
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=600)
            jh = {"Authorization": f"Bearer {admin}", "Content-Type": "application/json"}
            st, raw = _request(
                conn,
                "POST",
                "/api/v1/keys",
                json.dumps({"name": "bench", "role": "operator"}).encode(),
                jh,
            )
            assert st == 201, raw
            key = json.loads(raw)["key"]
            rows = _rounds(conn, jh, key, body, parquet, args.rows, args.repeat, proc.pid)
            p_stored = rows[-1]["stored"]
            rates = [args.rows / r["csv"] for r in rows]
            print(
                f"RESULT: best {max(rates):,.0f} samples/s, median {_mid(rates):,.0f} samples/s "
                f"end to end (target >= 500,000); stored {p_stored / args.rows:.2f} bytes/sample "
                f"(target <= 16); database {url.split(':')[0]}"
            )
            for label, num, den, target in (
                ("CSV over HTTP / pyarrow.csv.read_csv", "csv", "pa_csv", "<= 3"),
                ("Parquet over HTTP / pyarrow.parquet.read_table", "pq", "pa_pq", "<= 3"),
                ("identical CSV re-upload / new CSV upload", "csv_again", "csv", "<= 0.2"),
                ("identical Parquet re-upload / new Parquet upload", "pq_again", "pq", "<= 0.2"),
            ):
                ratios = [r[num] / r[den] for r in rows]
                print(
                    f"RATIO {label}: min {min(ratios):.2f} median {_mid(ratios):.2f} "
                    f"max {max(ratios):.2f} (target {target})"
                )
            for label, key_ in (("CSV", "csv"), ("Parquet", "pq")):
                server = [r[f"{key_}_cpu"] for r in rows]
                ref = [r[f"pa_{key_}_cpu"] for r in rows]
                print(
                    f"CPU {label}: server per new upload min {min(server):.2f} median "
                    f"{_mid(server):.2f} max {max(server):.2f} s; pyarrow's parse min "
                    f"{min(ref):.3f} median {_mid(ref):.3f} max {max(ref):.3f} s"
                )
            for line in (Path(tmp) / "serve.err").read_text().splitlines():
                if '"magbias.ingest"' in line:
                    d = json.loads(line)
                    print(
                        f"  server side: read body {d['read_ms']:.0f} ms, parse+encode+hash "
                        f"{d['prepare_ms']:.0f} ms, store {d['store_ms']:.0f} ms "
                        f"({'new' if d['new_pass'] else 'identical'})"
                    )
        finally:
            proc.terminate()
            proc.wait(timeout=30)
    if not args.no_profile:
        _profile(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
