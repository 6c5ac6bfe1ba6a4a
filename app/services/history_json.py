"""The bias history as JSON text straight from the stored columns: the JSON columns (bias,
sigma, valid axes, alert detail) are read as their stored text and spliced into the answer
(made compact by PostgreSQL; on SQLite, which runs in the server process, as stored: the
same JSON with a space after its commas and colons), so a long history is neither decoded
nor re-encoded value by value. The answer parses to the same document as the row-by-row
rendering (app.services.estimates.estimate_summary), keys in the same order."""

from __future__ import annotations

import datetime as dt
import json
from collections.abc import Callable, Sequence
from functools import lru_cache
from typing import Any

from sqlalchemy import DateTime, Text, cast, func, select, type_coerce
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from app.db.session import is_postgres
from calib_core import unix_to_iso


def _compact(column: Any) -> Any:
    """The stored JSON text, compact (the stored values hold numbers, booleans, null and
    axis names, never a ", " or ": " inside a string): REPLACE runs in the database."""
    return func.replace(func.replace(cast(column, Text), ", ", ","), ": ", ":")


#: the columns a history row shows, in its order (never the full ``result``)
HISTORY_COLUMNS = (
    Estimate.id,
    Estimate.job_id,
    Estimate.method,
    Estimate.epoch_unix,
    Estimate.valid_from_unix,
    Estimate.valid_to_unix,
    Estimate.bias_nT,
    Estimate.sigma_nT,
    Estimate.valid_axes,
    Estimate.accepted,
    Estimate.alert,
    Estimate.alert_detail,
    Estimate.created_at,
)
_JSON_COLUMNS = frozenset({"bias_nT", "sigma_nT", "valid_axes", "alert_detail"})


def _columns(text: Callable[[Any], Any]) -> tuple[Any, ...]:
    """:data:`HISTORY_COLUMNS` with the JSON ones as ``text`` of them, and the creation time
    as the driver's datetime as it comes (naive UTC on SQLite), without the per-row
    decorator."""
    return tuple(
        text(c)
        if c.key in _JSON_COLUMNS
        else type_coerce(c, DateTime(timezone=True))
        if c.key == "created_at"
        else c
        for c in HISTORY_COLUMNS
    )


#: PostgreSQL: compact JSON made by the database server; SQLite: the stored text (REPLACE
#: would run in this process: 1.5 of the 8 ms a year of history takes)
_COLUMNS_PG = _columns(_compact)
_COLUMNS_SQLITE = _columns(lambda column: cast(column, Text))


@lru_cache(maxsize=65_536)
def _iso(t_unix: float) -> str:
    return unix_to_iso(t_unix)


@lru_cache(maxsize=64)
def _string(value: str) -> str:
    return json.dumps(value)


@lru_cache(maxsize=65_536)
def _created(value: dt.datetime) -> str:
    """As unix_to_iso(created.timestamp()): UTC, milliseconds (truncated), ``Z``. Kept per
    value: a history asks for the same rows' creation times again and again."""
    if value.tzinfo is not None:
        value = value.astimezone(dt.UTC).replace(tzinfo=None)
    return value.isoformat(timespec="milliseconds") + "Z"


def _row(r: Sequence[Any]) -> str:
    (i, job, method, epoch, t0, t1, bias, sigma, valid, accepted, alert, detail, created) = r
    return (
        f'{{"id":{i},"job_id":{"null" if job is None else job},"method":{_string(method)},'
        f'"epoch":"{_iso(epoch)}","valid_from":"{_iso(t0)}","valid_to":"{_iso(t1)}",'
        f'"epoch_unix":{float(epoch)!r},"bias_nT":{bias},"sigma_nT":{sigma},'
        f'"valid_axes":{valid},"accepted":{"true" if accepted else "false"},'
        f'"alert":{"true" if alert else "false"},"alert_detail":{detail or "null"},'
        f'"created_at":"{_created(created)}"}}'
    )


def fetch(session: Session, where: Sequence[Any], limit: int | None) -> list[Any]:
    """The rows matching ``where`` as stored text, oldest first, at most ``limit``."""
    columns = _COLUMNS_PG if is_postgres(session) else _COLUMNS_SQLITE
    q = select(*columns).where(*where).order_by(Estimate.epoch_unix, Estimate.id)
    if limit is not None:
        q = q.limit(limit)
    return list(session.connection().execute(q).all())


def render(rows: Sequence[Any]) -> bytes:
    """The JSON list of fetched rows."""
    return ("[" + ",".join(map(_row, rows)) + "]").encode()
