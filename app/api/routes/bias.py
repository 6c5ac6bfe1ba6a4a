"""Current bias and bias history of a spacecraft."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request, Response
from sqlalchemy.orm import Session

from app.api.caching import (
    conditional,
    entity_tag,
    json_response,
    model_ordered,
    rendered_cache,
)
from app.api.deps import ReadSessionFactoryDep, ViewerInThread
from app.api.params import parse_time
from app.api.problems import problem_responses
from app.api.schemas import CurrentBias, HistoryRow
from app.errors import InvalidInputError
from app.ids import Id
from app.services import estimates as svc

router = APIRouter(prefix="/spacecraft/{spacecraft_id}/bias", tags=["bias"])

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
        "is the latest estimate's, for information only). 404 when there is none. "
        "`ETag` and `Cache-Control: private, no-cache`: send `If-None-Match` to get 304 while "
        "it is unchanged. Role: viewer."
    ),
    response_model=CurrentBias,
    responses={
        304: {"description": "unchanged since the ETag sent"},
        **problem_responses(401, 404),
    },
)
def current_bias(
    spacecraft_id: Id, request: Request, factory: ReadSessionFactoryDep, caller: ViewerInThread
) -> Response:
    caller.check()
    with factory() as session:
        doc, version = svc.current_bias_versioned(session, spacecraft_id)
    return conditional(
        request,
        entity_tag("current", spacecraft_id, version),
        lambda: json_response(model_ordered(CurrentBias, doc)),
    )


def _cursor(value: str | None) -> tuple[float, int] | None:
    """``after``: ``<epoch_unix>_<id>`` of the last row of the previous page."""
    if value is None or value == "":
        return None
    epoch, sep, ident = value.rpartition("_")
    try:
        out = (float(epoch), int(ident))
    except ValueError:
        out = None
    if not sep or out is None or not math.isfinite(out[0]):
        raise InvalidInputError(
            f"query parameter 'after': {value!r} is not a history cursor",
            errors=[{"field": "query.after", "message": "not a cursor (<epoch_unix>_<id>)"}],
        )
    return out


@router.get(
    "/history",
    summary="Bias history",
    description=(
        "Every estimate with from <= epoch <= to (ISO 8601 or Unix seconds), oldest first: "
        "id, job, method, epoch, validity, bias and sigma (nT, magnetometer frame), valid "
        "axes, accepted, alert (and what it compared). JSON list, or CSV with "
        "`Accept: text/csv` or `format=csv`. `limit` pages it: when more rows follow, "
        '`Link: <...>; rel="next"` gives the next page (`after`, a cursor). `ETag` and '
        "`Cache-Control: private, no-cache`: send `If-None-Match` to get 304 while it is "
        "unchanged. Role: viewer."
    ),
    response_model=list[HistoryRow],
    responses={
        200: {"content": {"text/csv": {"example": _HISTORY_CSV}}},
        304: {"description": "unchanged since the ETag sent"},
        **problem_responses(401, 404, 422),
    },
)
def bias_history(
    spacecraft_id: Id,
    request: Request,
    factory: ReadSessionFactoryDep,
    caller: ViewerInThread,
    from_: Annotated[str | None, Query(alias="from", description="ISO 8601 or Unix s")] = None,
    to: Annotated[str | None, Query(description="ISO 8601 or Unix seconds")] = None,
    method: Annotated[
        Literal["orbit_geometry", "twostep", "attitude_ls"] | None,
        Query(description="only this method"),
    ] = None,
    format: Annotated[Literal["json", "csv"] | None, Query(description="json or csv")] = None,
    limit: Annotated[
        int | None, Query(ge=1, le=100_000, description="at most this many rows (a page)")
    ] = None,
    after: Annotated[
        str | None, Query(description="the next page: the cursor of the `Link: rel=next`")
    ] = None,
) -> Response:
    caller.check()
    t0, t1 = parse_time(from_, "from"), parse_time(to, "to")
    cursor = _cursor(after)
    accept = request.headers.get("accept", "")
    csv_out = format == "csv" or (format is None and "text/csv" in accept)
    page: dict[str, Any] = {"from_unix": t0, "to_unix": t1, "method": method, "after": cursor}
    with factory() as session:
        return _history_response(request, session, spacecraft_id, csv_out, page, limit)


def _history_response(
    request: Request,
    session: Session,
    spacecraft_id: int,
    csv_out: bool,
    page: dict[str, Any],
    limit: int | None,
) -> Response:
    """The history answer (JSON or CSV, a page of ``limit`` rows), rendered once per tag."""
    version = svc.history_version(
        session,
        spacecraft_id,
        from_unix=page["from_unix"],
        to_unix=page["to_unix"],
        method=page["method"],
    )
    tag = entity_tag("history", spacecraft_id, csv_out, *page.values(), limit, version)

    def body() -> tuple[bytes, tuple[float, int] | None]:
        if not csv_out:
            return svc.history_json(session, spacecraft_id, **page, limit=limit)
        rows = svc.history(
            session,
            spacecraft_id,
            **page,
            limit=None if limit is None else limit + 1,
            model_terms=True,
        )
        if limit is None or len(rows) <= limit:
            return svc.history_csv(rows), None
        rows = rows[:limit]
        return svc.history_csv(rows), (rows[-1].epoch_unix, rows[-1].id)

    def render() -> Response:
        content, nxt = rendered_cache(request).get_or_render(tag, body)
        resp = Response(content, media_type="text/csv" if csv_out else "application/json")
        if nxt is not None:
            query = {k: v for k, v in request.query_params.items() if k != "after"}
            query["after"] = f"{nxt[0]!r}_{nxt[1]}"
            resp.headers["Link"] = f'<{request.url.path}?{urlencode(query)}>; rel="next"'
        return resp

    return conditional(request, tag, render)
