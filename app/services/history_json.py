"""The bias history as JSON text straight from the stored columns: the JSON columns (bias,
sigma, valid axes, alert detail) are read as their stored text and spliced into the answer
(made compact), so a long history is neither decoded nor re-encoded value by value. The
answer parses to the same document as the row-by-row rendering
(app.services.estimates.estimate_summary), keys in the same order."""

from __future__ import annotations

import json
from collections.abc import Sequence
from functools import lru_cache
from typing import Any

from sqlalchemy import Text, cast, select
from sqlalchemy.orm import Session

from app.db.jobs_models import Estimate
from calib_core import unix_to_iso


def _text(column: Any) -> Any:
    return cast(column, Text)


_COLUMNS = (
    Estimate.id,
    Estimate.job_id,
    Estimate.method,
    Estimate.epoch_unix,
    Estimate.valid_from_unix,
    Estimate.valid_to_unix,
    _text(Estimate.bias_nT),
    _text(Estimate.sigma_nT),
    _text(Estimate.valid_axes),
    Estimate.accepted,
    Estimate.alert,
    _text(Estimate.alert_detail),
    Estimate.created_at,
)


@lru_cache(maxsize=65_536)
def _iso(t_unix: float) -> str:
    return unix_to_iso(t_unix)


def _compact(raw: str | None) -> str:
    """Stored JSON text, compact (the stored values hold numbers, booleans, null and axis
    names, never a ", " or ": " inside a string)."""
    if raw is None:
        return "null"
    return raw.replace(", ", ",").replace(": ", ":")


def _row(r: Sequence[Any]) -> str:
    (i, job, method, epoch, t0, t1, bias, sigma, valid, accepted, alert, detail, created) = r
    return (
        f'{{"id":{i},"job_id":{"null" if job is None else job},"method":{json.dumps(method)},'
        f'"epoch":"{_iso(epoch)}","valid_from":"{_iso(t0)}","valid_to":"{_iso(t1)}",'
        f'"epoch_unix":{float(epoch)!r},"bias_nT":{_compact(bias)},'
        f'"sigma_nT":{_compact(sigma)},"valid_axes":{_compact(valid)},'
        f'"accepted":{"true" if accepted else "false"},"alert":{"true" if alert else "false"},'
        f'"alert_detail":{_compact(detail)},"created_at":"{unix_to_iso(created.timestamp())}"}}'
    )


def fetch(session: Session, where: Sequence[Any], limit: int | None) -> list[Any]:
    """The rows matching ``where`` as stored text, oldest first, at most ``limit``."""
    q = select(*_COLUMNS).where(*where).order_by(Estimate.epoch_unix, Estimate.id)
    if limit is not None:
        q = q.limit(limit)
    return list(session.connection().execute(q).all())


def render(rows: Sequence[Any]) -> bytes:
    """The JSON list of fetched rows."""
    return ("[" + ",".join(_row(r) for r in rows) + "]").encode()
