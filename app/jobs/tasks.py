"""Job kinds and what they do. A task computes outside any transaction and returns a ``store``
function that the worker runs inside the job's fenced completion (app.db.queue.complete), so
that results are stored exactly once, by the worker that still owns the job.

``estimation``: load the passes in [from, to], the TLE history and the configuration snapshot
of the job, run the estimator (``method`` "all": every applicable method side by side) and
store one estimate per method result. The samples carry their on-board bias (their ``ob_*``
columns, else the recorded uplinks: app.services.onboard), so the estimators work on the raw
field and estimate the total bias; the job's result names the source as ``onboard_source``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError
from sqlalchemy.orm import Session, sessionmaker

from app.db.queue import ClaimedJob
from app.errors import InvalidInputError, NotFoundError
from app.services import ephemerides as eph_svc
from app.services import estimates as est_svc
from app.services import indices as index_svc
from app.services import onboard as ob_svc
from app.services import spacecraft as sc_svc
from app.settings import Settings
from app.spacecraft_config import SpacecraftConfig
from calib_core import EstimationInputError, unix_to_iso

_log = logging.getLogger("magbias.jobs")

StoreFn = Callable[[Session], dict[str, Any]]


class JobInputError(Exception):
    """The job cannot succeed as posted (bad parameters, no data): fail it without retrying."""


#: errors that fail a job at once: retrying cannot help
NON_RETRYABLE: tuple[type[BaseException], ...] = (
    JobInputError,
    EstimationInputError,
    InvalidInputError,
    NotFoundError,
    ValidationError,
)


@dataclass
class TaskContext:
    factory: sessionmaker[Session]
    job: ClaimedJob
    settings: Settings
    progress: Callable[[str], None]


Task = Callable[[TaskContext], StoreFn]


def _config(params: Mapping[str, Any]) -> SpacecraftConfig:
    try:
        return SpacecraftConfig.model_validate(params.get("config") or {})
    except ValidationError as exc:
        raise JobInputError(f"invalid configuration in the job: {exc}") from None


def run_estimation(ctx: TaskContext) -> StoreFn:
    """The ``estimation`` task (module docstring)."""
    from calib_core import estimate, estimate_all

    job = ctx.job
    p = job.params
    if job.spacecraft_id is None:
        raise JobInputError("an estimation job needs a spacecraft")
    sc_id = job.spacecraft_id
    try:
        t0, t1 = float(p["from_unix"]), float(p["to_unix"])
    except (KeyError, TypeError, ValueError):
        raise JobInputError("an estimation job needs numeric from_unix and to_unix") from None
    cfg = _config(p)
    method = p.get("method") or cfg.estimation.method
    ctx.progress(f"loading samples {unix_to_iso(t0)} .. {unix_to_iso(t1)}")
    with ctx.factory() as s:
        sc_svc.get(s, sc_id)
        tles = sc_svc.tles(s, sc_id)
        oems = eph_svc.oems_for(s, sc_id, t0, t1)
        tm, ob_source = ob_svc.load_samples(s, sc_id, t0, t1)
        indices = None
        if len(tm) and cfg.estimation.selection.active:
            span = (float(tm.time_unix.min()), float(tm.time_unix.max()))
            indices = index_svc.load_for_span(s, *span)
    if len(tm) == 0:
        raise JobInputError(
            f"no samples of spacecraft {sc_id} between {unix_to_iso(t0)} and {unix_to_iso(t1)}"
        )
    ctx.progress(f"estimating ({method}) from {len(tm)} samples")
    alert_sigma = ctx.settings.bias_alert_sigma
    if method == "all":
        comp = estimate_all(
            tm,
            tles,
            cfg.to_estimation_config("all"),
            progress=ctx.progress,
            indices=indices,
            oems=oems,
        )
        if not comp.results:
            reasons = "; ".join(f"{k}: {v}" for k, v in comp.skipped.items())
            raise JobInputError(f"no estimator applies to these data ({reasons})")
        names = list(comp.results)
        results = [comp.results[m] for m in names]

        def store_all(session: Session) -> dict[str, Any]:
            rows = est_svc.store_estimates(session, sc_id, job.id, results, alert_sigma=alert_sigma)
            out: dict[str, Any] = est_svc.jsonable(comp.to_dict())
            out["estimate_ids"] = {m: r.id for m, r in zip(names, rows, strict=True)}
            out["accepted"] = {m: r.accepted for m, r in zip(names, rows, strict=True)}
            out["alert"] = {m: r.alert for m, r in zip(names, rows, strict=True)}
            out["onboard_source"] = ob_source
            return out

        return store_all

    result = estimate(
        tm,
        tles,
        cfg.to_estimation_config(method),
        progress=ctx.progress,
        indices=indices,
        oems=oems,
    )

    def store_one(session: Session) -> dict[str, Any]:
        (row,) = est_svc.store_estimates(session, sc_id, job.id, [result], alert_sigma=alert_sigma)
        out = dict(row.result)
        out.update(
            estimate_id=row.id, accepted=row.accepted, alert=row.alert, onboard_source=ob_source
        )
        return out

    return store_one
