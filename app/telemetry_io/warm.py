"""Small valid passes of every format, parsed once when the server starts (:func:`warm_up`).

The first parse of a format in a process pays one-time costs that later parses do not: library
code paged in, Arrow's thread pool and memory pool, the Parquet reader's and zlib's buffers
(measured with ``bench/upload_memory.py --cold``: up to 25 MB for the first Parquet parse).
Paying them at start keeps them out of the first upload's time and memory, so the memory of
every upload is its own (the bound of the package docstring).
"""

from __future__ import annotations

import io
import json
from collections.abc import Callable, Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from calib_core import Telemetry, unix_to_iso_array

from .export import write_pass_csv

_T0 = 1_773_964_800.0  # 2026-03-20T00:00:00Z


def _columns(rows: int) -> dict[str, np.ndarray]:
    i = np.arange(rows)
    return {
        "time": _T0 + 0.1 * i,
        "bx": 20_000.0 + (i % 97) + 0.125,
        "by": -15_000.0 - (i % 89) - 0.25,
        "bz": 30_000.0 + (i % 83) + 0.5,
        "mode": np.where((i // 500) % 2 == 0, "earth", "sun"),
        "mtq": (i % 50 == 0).astype(np.int8),
    }


def warm_up_bodies(rows: int = 2_000) -> Iterator[tuple[bytes, str]]:
    """(body, content type) of a valid pass of ``rows`` samples in every format and layout
    the readers treat differently: CSV (ISO times), JSON (ISO and Unix times), NPZ stored and
    deflated (``datetime64`` times), Parquet (float and ISO string times)."""
    c = _columns(rows)
    tm = Telemetry(
        time_unix=c["time"],
        b_nT=np.column_stack([c["bx"], c["by"], c["bz"]]),
        mode=c["mode"],
        mtq=c["mtq"].astype(bool),
    )
    yield write_pass_csv(tm), "text/csv"
    iso = unix_to_iso_array(c["time"])
    for times in (iso.tolist(), c["time"].tolist()):
        doc = {"time": times, **{k: c[k].tolist() for k in ("bx", "by", "bz", "mode", "mtq")}}
        yield json.dumps(doc, separators=(",", ":")).encode(), "application/json"
    arrays = {**c, "time": (c["time"] * 1e9).astype(np.int64).astype("datetime64[ns]")}
    savers: tuple[Callable[..., None], ...] = (np.savez, np.savez_compressed)
    for save in savers:
        buf = io.BytesIO()
        save(buf, **arrays)
        yield buf.getvalue(), "application/x-npz"
    for times in (c["time"], iso):
        out = io.BytesIO()
        pq.write_table(pa.table({**{k: pa.array(v) for k, v in c.items()}, "time": times}), out)
        yield out.getvalue(), "application/vnd.apache.parquet"


def warm_up(parse: Callable[[bytes, str], object], rows: int = 2_000) -> None:
    """Parse every body of :func:`warm_up_bodies` with ``parse`` (``parse_pass``)."""
    for body, content_type in warm_up_bodies(rows):
        parse(body, content_type)
