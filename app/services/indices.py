"""Geomagnetic indices (Kp, Dst) for quiet-time selection: parse an upload, replace the
uploaded span, list, and load the series an estimate needs.

Accepted uploads (one kind per upload):

- CSV with the header ``time,value``; time ISO 8601 or Unix seconds, the start of the interval
  the value holds for (Kp: 3 h on 00, 03, ... 21 UTC; Dst: 1 h on the hour). Kp may also be
  written in thirds (``2o``, ``2+``, ``3-``).
- Kp: the GFZ text file (``Kp_ap_since_1932.txt``, ``Kp_ap_nowcast.txt``): ``#`` comments, then
  ``YYYY MM DD hh.h hh._m days days_m Kp ap D``; Kp -1 (not yet observed) rows are skipped.
- Dst: the Kyoto WDC format (120-byte ``DST`` records: 24 hourly values, base value x 100 nT
  plus the hourly value, 9999 missing, skipped).

Every error names the row and field (422) and nothing is stored.
"""

from __future__ import annotations

import csv
import datetime as dt
import io
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import delete, func, select
from sqlalchemy.orm import Session

from app.db.indices_models import GeomagneticIndexValue
from app.errors import InvalidInputError
from calib_core import (
    INDEX_KINDS,
    INDEX_RANGE,
    TIME_MAX_UNIX_S,
    TIME_MIN_UNIX_S,
    GeomagneticIndices,
    IndexSeries,
    parse_time,
    unix_to_iso,
)

#: grid of the stamps (s): Kp every 3 h, Dst every hour
_GRID_S = {"kp": 3 * 3600.0, "dst": 3600.0}
_KP_THIRDS = re.compile(r"^([0-9])([o+-])$")
MAX_ROWS = 500_000


@dataclass(frozen=True)
class ParsedIndex:
    kind: str
    time_unix: list[float]
    value: list[float]
    source_format: str


def _fail(row: int | None, field: str, message: str) -> InvalidInputError:
    where = f"row {row}, " if row is not None else ""
    return InvalidInputError(
        f"{where}field {field!r}: {message}",
        errors=[{"row": row, "field": field, "message": message}],
    )


def _kp_value(text: str, row: int) -> float:
    m = _KP_THIRDS.match(text)
    if m:
        base = float(m.group(1))
        return base + {"o": 0.0, "+": 1 / 3, "-": -1 / 3}[m.group(2)]
    return _number(text, row, "value")


def _number(text: str, row: int, field: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise _fail(row, field, f"{text!r} is not a number") from None
    if not np.isfinite(v):
        raise _fail(row, field, f"{text!r} is not finite")
    return v


def _parse_csv(kind: str, text: str) -> ParsedIndex:
    reader = csv.reader(io.StringIO(text))
    try:
        return _parse_csv_rows(kind, reader)
    except csv.Error as exc:  # e.g. a lone carriage return inside a line
        raise _fail(reader.line_num, "row", f"not valid CSV: {exc}") from None


def _parse_csv_rows(kind: str, reader: Any) -> ParsedIndex:
    header = next(reader, None)
    if header is None or [h.strip().lower() for h in header] != ["time", "value"]:
        raise _fail(1, "header", "the first line must be the header 'time,value'")
    times: list[float] = []
    values: list[float] = []
    for row, rec in enumerate(reader, start=1):
        if not rec or all(not c.strip() for c in rec):
            continue
        if len(rec) != 2:
            raise _fail(row, "row", f"expected 2 fields (time,value), got {len(rec)}")
        try:
            t = parse_time(rec[0].strip())
        except ValueError as exc:
            raise _fail(row, "time", str(exc)) from None
        raw = rec[1].strip()
        times.append(t)
        values.append(_kp_value(raw, row) if kind == "kp" else _number(raw, row, "value"))
    return ParsedIndex(kind, times, values, "csv")


def _parse_gfz_kp(text: str) -> ParsedIndex:
    times: list[float] = []
    values: list[float] = []
    for row, line in enumerate(text.splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        f = line.split()
        if len(f) < 8:
            raise _fail(row, "line", "a GFZ Kp line has at least 8 fields (YYYY MM DD hh.h ...)")
        try:
            hour = float(f[3])
            if not 0.0 <= hour < 24.0:
                raise ValueError(hour)
            t = _day_start(int(f[0]), int(f[1]), int(f[2])) + hour * 3600.0
        except (ValueError, OverflowError):
            raise _fail(row, "time", f"{' '.join(f[:4])!r} is not a date and hour") from None
        kp = _number(f[7], row, "Kp")
        if kp == -1.0:
            continue  # not yet observed
        times.append(float(t))
        values.append(kp)
    return ParsedIndex("kp", times, values, "gfz")


def _parse_wdc_dst(text: str) -> ParsedIndex:
    times: list[float] = []
    values: list[float] = []
    for row, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        if not line.startswith("DST") or len(line.rstrip("\n")) < 116:
            raise _fail(row, "line", "a WDC Dst record starts with 'DST' and is 120 bytes long")
        try:
            century = line[14:16].strip() or "19"
            year = int(century + line[3:5])
            month, day = int(line[5:7]), int(line[8:10])
            base = int(line[16:20] or 0) * 100
            day0 = _day_start(year, month, day)
        except (ValueError, OverflowError):
            raise _fail(row, "date", f"{line[:20]!r} is not a WDC date and base value") from None
        for h in range(24):
            cell = line[20 + 4 * h : 24 + 4 * h]
            try:
                v = int(cell)
            except ValueError:
                raise _fail(row, f"hour {h + 1}", f"{cell!r} is not an integer") from None
            if v == 9999:
                continue
            times.append(float(day0 + 3600 * h))
            values.append(float(base + v))
    return ParsedIndex("dst", times, values, "wdc")


def _day_start(year: int, month: int, day: int) -> float:
    """Unix s of 00:00 UTC of a date (ValueError for an impossible date)."""
    return dt.datetime(year, month, day, tzinfo=dt.UTC).timestamp()


def parse_upload(kind: str, body: bytes) -> ParsedIndex:
    """Parse an upload (CSV, GFZ Kp text or Kyoto WDC Dst) and validate every value."""
    if kind not in INDEX_KINDS:
        raise _fail(None, "kind", f"must be one of {list(INDEX_KINDS)}")
    try:
        text = body.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _fail(None, "body", "not UTF-8 text") from None
    first = next((ln for ln in text.splitlines() if ln.strip()), "")
    if kind == "dst" and first.startswith("DST"):
        parsed = _parse_wdc_dst(text)
    elif kind == "kp" and (first.lstrip().startswith("#") or len(first.split()) >= 8):
        parsed = _parse_gfz_kp(text)
    else:
        parsed = _parse_csv(kind, text)
    _validate(parsed)
    return parsed


def _validate(p: ParsedIndex) -> None:
    if not p.time_unix:
        raise _fail(None, "body", "no index values")
    if len(p.time_unix) > MAX_ROWS:
        raise _fail(None, "body", f"more than {MAX_ROWS} values")
    lo, hi = INDEX_RANGE[p.kind]
    grid = _GRID_S[p.kind]
    seen: dict[float, int] = {}
    for row, (t, v) in enumerate(zip(p.time_unix, p.value, strict=True), start=1):
        if not TIME_MIN_UNIX_S <= t <= TIME_MAX_UNIX_S:
            raise _fail(row, "time", f"{t} s is outside the supported time range")
        if not lo <= v <= hi:
            raise _fail(row, "value", f"{v} is outside [{lo}, {hi}] for {p.kind}")
        if abs(t / grid - round(t / grid)) > 1e-9:
            step = "3 h (00, 03, ... 21 UTC)" if p.kind == "kp" else "1 h"
            raise _fail(row, "time", f"{unix_to_iso(t)} is not on the {step} grid of {p.kind}")
        if t in seen:
            raise _fail(row, "time", f"{unix_to_iso(t)} repeats row {seen[t]}")
        seen[t] = row


def replace_span(session: Session, parsed: ParsedIndex) -> dict[str, Any]:
    """Replace the stored values of the kind inside [first, last] of the upload (idempotent;
    one transaction, committed)."""
    t_from, t_to = min(parsed.time_unix), max(parsed.time_unix)
    in_span = (
        (GeomagneticIndexValue.kind == parsed.kind)
        & (GeomagneticIndexValue.time_unix >= t_from)
        & (GeomagneticIndexValue.time_unix <= t_to)
    )
    removed = session.scalar(select(func.count()).select_from(GeomagneticIndexValue).where(in_span))
    session.execute(delete(GeomagneticIndexValue).where(in_span))
    session.add_all(
        GeomagneticIndexValue(kind=parsed.kind, time_unix=t, value=v)
        for t, v in zip(parsed.time_unix, parsed.value, strict=True)
    )
    session.commit()
    return {
        "kind": parsed.kind,
        "from": unix_to_iso(t_from),
        "to": unix_to_iso(t_to),
        "values": len(parsed.time_unix),
        "replaced": int(removed or 0),
        "format": parsed.source_format,
    }


def _rows(
    session: Session, kind: str, from_unix: float | None, to_unix: float | None
) -> list[tuple[float, float]]:
    q = select(GeomagneticIndexValue.time_unix, GeomagneticIndexValue.value).where(
        GeomagneticIndexValue.kind == kind
    )
    if from_unix is not None:
        q = q.where(GeomagneticIndexValue.time_unix >= from_unix)
    if to_unix is not None:
        q = q.where(GeomagneticIndexValue.time_unix <= to_unix)
    return [(float(t), float(v)) for t, v in session.execute(q.order_by("time_unix"))]


def list_values(
    session: Session, kind: str, from_unix: float | None, to_unix: float | None
) -> list[dict[str, Any]]:
    """Stored values of a kind with from <= time <= to, oldest first."""
    rows = _rows(session, kind, from_unix, to_unix)
    return [{"time": unix_to_iso(t), "value": v} for t, v in rows]


def load_for_span(session: Session, from_unix: float, to_unix: float) -> GeomagneticIndices:
    """The index series covering [from, to] (values whose interval overlaps it)."""
    out: dict[str, IndexSeries | None] = {}
    for kind in INDEX_KINDS:
        rows = _rows(session, kind, from_unix - _GRID_S[kind], to_unix)
        out[kind] = (
            IndexSeries.of(kind, [t for t, _ in rows], [v for _, v in rows]) if rows else None
        )
    return GeomagneticIndices(kp=out["kp"], dst=out["dst"])
