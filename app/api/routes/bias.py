"""Current bias and bias history of a spacecraft, and the job/alert metrics in /metrics."""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from typing import Annotated, Any, Literal

from fastapi import APIRouter, FastAPI, Query, Request, Response
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector
from sqlalchemy.orm import Session, sessionmaker

from app import metrics
from app.api.deps import Id, SessionDep, Viewer
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.jobs.queue import counts_by_status
from app.services import estimates as svc

_log = logging.getLogger("magbias.api")


class _JobsCollector(Collector):
    """Read at scrape time from the database, so that estimates stored by worker processes
    count too: ``magbias_bias_alerts_total{spacecraft_id}`` (estimates flagged by the bias
    change alert) and ``magbias_jobs{state}`` (jobs per state)."""

    def __init__(self) -> None:
        self.factories: list[sessionmaker[Session]] = []

    def _families(self) -> tuple[CounterMetricFamily, GaugeMetricFamily]:
        return (
            CounterMetricFamily(
                "magbias_bias_alerts",
                "Estimates flagged because the bias changed by more than "
                "MAGBIAS_BIAS_ALERT_SIGMA combined sigmas, by spacecraft.",
                labels=["spacecraft_id"],
            ),
            GaugeMetricFamily("magbias_jobs", "Background jobs by state.", labels=["state"]),
        )

    def describe(self) -> Iterator[Metric]:
        yield from self._families()

    def collect(self) -> Iterator[Metric]:
        if not self.factories:
            return
        alerts, jobs = self._families()
        try:
            with self.factories[-1]() as s:
                for sc_id, n in svc.alert_counts(s):
                    alerts.add_metric([str(sc_id)], n)
                for state, n in counts_by_status(s).items():
                    jobs.add_metric([state], n)
        except Exception as exc:  # a scrape must not fail because the database is down
            _log.warning("job metrics unavailable: %s", exc)
            return
        yield alerts
        yield jobs


_COLLECTOR = _JobsCollector()
metrics.REGISTRY.register(_COLLECTOR)


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    factory = app.state.sessionmaker
    _COLLECTOR.factories.append(factory)
    try:
        yield
    finally:
        _COLLECTOR.factories.remove(factory)


router = APIRouter(prefix="/spacecraft/{spacecraft_id}/bias", tags=["bias"], lifespan=_lifespan)

_CURRENT_EXAMPLE = {
    "estimate_id": 12,
    "job_id": 7,
    "method": "orbit_geometry",
    "bias_nT": [999.9, -803.3, 600.3],
    "sigma_nT": [0.2, 0.8, 0.3],
    "valid_axes": [True, True, True],
    "axis_sources": [
        {"estimate_id": 12, "epoch": "2026-03-21T00:00:00.000Z", "method": "orbit_geometry"},
        {"estimate_id": 12, "epoch": "2026-03-21T00:00:00.000Z", "method": "orbit_geometry"},
        {"estimate_id": 12, "epoch": "2026-03-21T00:00:00.000Z", "method": "orbit_geometry"},
    ],
    "epoch": "2026-03-21T00:00:00.000Z",
    "valid_from": "2026-03-20T00:00:00.000Z",
    "valid_to": "2026-03-21T00:00:00.000Z",
}


_HISTORY_ROW = {
    "id": 12,
    "job_id": 7,
    "method": "orbit_geometry",
    "epoch": "2026-03-21T00:00:00.000Z",
    "valid_from": "2026-03-20T00:00:00.000Z",
    "valid_to": "2026-03-21T00:00:00.000Z",
    "bias_nT": [999.9, -803.3, 600.3],
    "sigma_nT": [0.2, 0.8, 0.3],
    "valid_axes": [True, True, True],
    "accepted": True,
    "alert": False,
    "alert_detail": None,
}
_HISTORY_CSV = (
    "id,job_id,method,epoch,valid_from,valid_to,bias_x_nT,bias_y_nT,bias_z_nT,"
    "sigma_x_nT,sigma_y_nT,sigma_z_nT,valid_x,valid_y,valid_z,accepted,alert\n"
    "12,7,orbit_geometry,2026-03-21T00:00:00.000Z,2026-03-20T00:00:00.000Z,"
    "2026-03-21T00:00:00.000Z,999.9,-803.3,600.3,0.2,0.8,0.3,true,true,true,true,false\n"
)


@router.get(
    "/current",
    summary="Current bias",
    description=(
        "The result fields of the latest accepted estimate (an estimate with at least one "
        "valid axis), except `bias_nT`, `sigma_nT` and `valid_axes`, which are composed per "
        "axis from the latest accepted estimate valid on that axis (by epoch); "
        "`axis_sources` names it per axis (null: no estimate determines that axis, its value "
        "is the latest estimate's, for information only). 404 when there is none. Role: viewer."
    ),
    responses={
        200: {"content": {"application/json": {"example": _CURRENT_EXAMPLE}}},
        **problem_responses(401, 404),
    },
)
def current_bias(spacecraft_id: Id, session: SessionDep, _: Viewer) -> dict[str, Any]:
    return svc.current_bias(session, spacecraft_id)


@router.get(
    "/history",
    summary="Bias history",
    description=(
        "Every estimate with from <= epoch <= to (ISO 8601 or Unix seconds), oldest first: "
        "id, job, method, epoch, validity, bias and sigma (nT, magnetometer frame), valid "
        "axes, accepted, alert (and what it compared). JSON list, or CSV with "
        "`Accept: text/csv` or `format=csv`. Role: viewer."
    ),
    responses={
        200: {
            "content": {
                "application/json": {"example": [_HISTORY_ROW]},
                "text/csv": {"example": _HISTORY_CSV},
            }
        },
        **problem_responses(401, 404, 422),
    },
)
def bias_history(
    spacecraft_id: Id,
    request: Request,
    session: SessionDep,
    _: Viewer,
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
    method: Annotated[
        Literal["orbit_geometry", "twostep", "attitude_ls"] | None,
        Query(description="only this method"),
    ] = None,
    format: Annotated[Literal["json", "csv"] | None, Query(description="json or csv")] = None,
) -> Any:
    rows = svc.history(
        session,
        spacecraft_id,
        from_unix=parse_time(from_, "from"),
        to_unix=parse_time(to, "to"),
        method=method,
    )
    accept = request.headers.get("accept", "")
    if format == "csv" or (format is None and "text/csv" in accept):
        return Response(svc.history_csv(rows), media_type="text/csv")
    return [svc.estimate_summary(e) for e in rows]
