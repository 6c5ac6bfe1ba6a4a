"""The audit log: every successful write through the API or the dashboard, recorded by one
hook (app.api.audit_hook) with who (key id, name, role), what (method, route template, an
action name, the ids of the path and of what was created), when, and from where (the client
address as the server sees it: behind a proxy, the proxy's). Request bodies are never stored,
so neither keys nor webhook secrets reach the log.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.db.oploop_models import AuditEntry
from app.db.types import utcnow
from app.errors import InvalidInputError
from calib_core import unix_to_iso

#: the route recorded for ``magbias apikey create`` (method ``CLI``, status 0: no request)
CLI_APIKEY_CREATE = "magbias apikey create"
#: (method, route template after the API prefix) -> action
ACTIONS: dict[tuple[str, str], str] = {
    ("POST", "/spacecraft"): "spacecraft.create",
    ("PATCH", "/spacecraft/{spacecraft_id}"): "spacecraft.update",
    ("POST", "/spacecraft/{spacecraft_id}/tles"): "tle.add",
    ("POST", "/spacecraft/{spacecraft_id}/ephemerides"): "ephemeris.add",
    ("POST", "/spacecraft/{spacecraft_id}/passes"): "pass.upload",
    ("POST", "/spacecraft/{spacecraft_id}/estimations"): "estimation.start",
    ("POST", "/spacecraft/{spacecraft_id}/bias/approvals"): "approval.create",
    ("POST", "/spacecraft/{spacecraft_id}/bias/approvals/{approval_id}/uplink"): "uplink.record",
    ("PUT", "/indices/{kind}"): "indices.upload",
    ("POST", "/keys"): "key.create",
    ("DELETE", "/keys/{key_id}"): "key.revoke",
    ("POST", "/webhooks"): "webhook.create",
    ("DELETE", "/webhooks/{webhook_id}"): "webhook.deactivate",
    ("POST", "/ui/spacecraft/{spacecraft_id}/estimations"): "estimation.start",
    ("POST", "/ui/spacecraft/{spacecraft_id}/approvals"): "approval.create",
    ("POST", "/ui/spacecraft/{spacecraft_id}/approvals/{approval_id}/uplink"): "uplink.record",
    ("CLI", CLI_APIKEY_CREATE): "key.create",
    ("POST", "/ui/login"): "ui.login",
    ("POST", "/ui/logout"): "ui.logout",
}
#: the ids taken from a JSON answer (never any other member)
ANSWER_IDS = ("id", "job_id", "estimate_id", "approval_id", "pass_id")


def action_of(method: str, route: str) -> str:
    short = route.removeprefix("/api/v1")
    return ACTIONS.get((method, short), f"{method} {route}")


def record(
    session: Session,
    *,
    principal: Any,
    method: str,
    route: str,
    status: int,
    path_params: dict[str, Any],
    answer_ids: dict[str, Any],
    client: str | None,
    request_id: str | None,
) -> AuditEntry:
    action = action_of(method, route)
    target: dict[str, Any] = {**{k: _id(v) for k, v in path_params.items()}, **answer_ids}
    sc_id = target.get("spacecraft_id")
    if sc_id is None and action == "spacecraft.create":
        sc_id = answer_ids.get("id")
    entry = AuditEntry(
        at=utcnow(),
        key_id=getattr(principal, "key_id", None),
        key_name=getattr(principal, "name", None),
        role=getattr(principal, "role", None),
        method=method,
        route=route,
        action=action,
        status=status,
        spacecraft_id=sc_id if isinstance(sc_id, int) else None,
        target=target,
        client=client,
        request_id=request_id,
    )
    session.add(entry)
    session.commit()
    return entry


def _id(v: Any) -> Any:
    try:
        return int(v)
    except (TypeError, ValueError):
        return str(v)[:200]


def query(
    session: Session,
    *,
    from_unix: float | None,
    to_unix: float | None,
    key_id: int | None = None,
    spacecraft_id: int | None = None,
    action: str | None = None,
    limit: int = 100,
    offset: int = 0,
) -> tuple[list[AuditEntry], int]:
    """Entries with from <= at <= to, newest first, and the total matching."""
    import datetime as dt

    if from_unix is not None and to_unix is not None and from_unix > to_unix:
        raise InvalidInputError(
            "'from' is after 'to'",
            errors=[{"field": "query.from", "message": "must not be after 'to'"}],
        )
    q = select(AuditEntry)
    if from_unix is not None:
        q = q.where(AuditEntry.at >= dt.datetime.fromtimestamp(from_unix, dt.UTC))
    if to_unix is not None:
        q = q.where(AuditEntry.at <= dt.datetime.fromtimestamp(to_unix, dt.UTC))
    if key_id is not None:
        q = q.where(AuditEntry.key_id == key_id)
    if spacecraft_id is not None:
        q = q.where(AuditEntry.spacecraft_id == spacecraft_id)
    if action is not None:
        q = q.where(AuditEntry.action == action)
    total = int(session.execute(select(func.count()).select_from(q.subquery())).scalar_one())
    rows = session.execute(q.order_by(AuditEntry.id.desc()).limit(limit).offset(offset)).scalars()
    return list(rows), total


def view(e: AuditEntry) -> dict[str, Any]:
    return {
        "id": e.id,
        "at": unix_to_iso(e.at.timestamp()),
        "key": {"id": e.key_id, "name": e.key_name, "role": e.role},
        "action": e.action,
        "method": e.method,
        "route": e.route,
        "status": e.status,
        "spacecraft_id": e.spacecraft_id,
        "target": e.target,
        "client": e.client,
        "request_id": e.request_id,
    }
