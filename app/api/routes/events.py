"""``GET /events``: the event log as server-sent events (``text/event-stream``).

Each event is ``id: <event id>``, ``event: <type>``, ``data: <the webhook payload JSON>``.
The stream polls the events table (every ``POLL_S``), so it carries events of every process
(API, workers, scheduler). A client resumes with ``Last-Event-ID`` (sent by EventSource on
reconnect) or ``after=``; without either the stream starts with new events only. A comment
line every ``KEEPALIVE_S`` keeps proxies from closing an idle stream. A key limited to some
spacecraft sees only their events.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Header, Query, Request
from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session, sessionmaker
from starlette.concurrency import run_in_threadpool

from app.api.deps import SessionFactoryDep, Viewer
from app.api.problems import problem_responses
from app.errors import InvalidInputError
from app.event_types import EVENT_TYPES, check_event_types
from app.ids import MAX_ID
from app.services import events as svc

router = APIRouter(prefix="/events", tags=["events"])

POLL_S = 0.5
KEEPALIVE_S = 15.0


def _start(factory: sessionmaker[Session]) -> int:
    with factory() as s:
        return svc.last_id(s)


@router.get(
    "",
    summary="Event stream (server-sent events)",
    description=(
        f"`text/event-stream` of {', '.join(f'`{t}`' for t in EVENT_TYPES)}; `types` "
        "filters. Resume with `Last-Event-ID` or `after`. Role: viewer."
    ),
    response_class=StreamingResponse,
    responses={
        200: {
            "content": {
                "text/event-stream": {
                    "example": 'id: 40\nevent: bias.jump\ndata: {"type":"bias.jump",'
                    '"timestamp":"2026-03-21T02:00:03.000Z","data":{"estimate_id":12,'
                    '"spacecraft_id":1,"event_id":40}}\n\n'
                }
            }
        },
        **problem_responses(401, 422),
    },
)
async def stream_events(
    request: Request,
    factory: SessionFactoryDep,
    principal: Viewer,
    after: Annotated[int | None, Query(ge=0, le=MAX_ID, description="events after this id")] = None,
    types: Annotated[list[str] | None, Query(description="only these types")] = None,
    last_event_id: Annotated[str | None, Header()] = None,
) -> StreamingResponse:
    try:
        wanted = check_event_types(types or [])
    except ValueError as exc:
        raise InvalidInputError(
            str(exc), errors=[{"field": "query.types", "message": str(exc)}]
        ) from None
    if after is None and last_event_id and last_event_id.isdigit():
        after = int(last_event_id)
    cursor = after if after is not None else await run_in_threadpool(_start, factory)
    scope = getattr(principal, "spacecraft_ids", None)

    return StreamingResponse(
        svc.stream(
            factory,
            request.is_disconnected,
            cursor=cursor,
            scope=scope,
            types=wanted,
            poll_s=POLL_S,
            keepalive_s=KEEPALIVE_S,
        ),
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )
