"""Keys limited to some spacecraft (``POST /keys {"spacecraft": [names]}``,
``magbias apikey create --spacecraft NAME``).

To such a key every other spacecraft does not exist: 404 on every route with a
``{spacecraft_id}`` (checked once, where the caller is authenticated), fleet lists, jobs and
events hold only its spacecraft, and ``/metrics`` keeps only the series labelled with one of
its spacecraft (the fleet-wide series would tell about the others). A limited key cannot be
an admin key: admin calls act on the whole fleet.
"""

from __future__ import annotations

import re
from collections.abc import Collection, Mapping, Sequence
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db.models import Spacecraft
from app.db.oploop_models import KeySpacecraft
from app.errors import InvalidInputError, NotFoundError
from app.text_rules import name_problem


def spacecraft_of_key(session: Session, key_id: int) -> frozenset[int] | None:
    """The spacecraft ids a key is limited to; None: not limited."""
    ids = session.execute(
        select(KeySpacecraft.spacecraft_id).where(KeySpacecraft.key_id == key_id)
    ).scalars()
    out = frozenset(int(i) for i in ids)
    return out or None


def resolve_names(session: Session, names: Sequence[str], role: str) -> list[int]:
    """Spacecraft ids of ``names`` (422 naming an unknown one, or an admin key)."""
    if role == "admin":
        raise InvalidInputError(
            "a key limited to spacecraft cannot have the admin role (admin calls act on the "
            "whole fleet); use operator or viewer",
            errors=[{"field": "body.spacecraft", "message": "not allowed with role admin"}],
        )
    for i, name in enumerate(names):
        problem = name_problem(name.strip())
        if problem is not None:  # no spacecraft has such a name (nor could the database hold it)
            raise InvalidInputError(
                f"spacecraft[{i}]: {problem}",
                errors=[{"field": f"body.spacecraft[{i}]", "message": problem}],
            )
    wanted = list(dict.fromkeys(n.strip() for n in names))
    rows = session.execute(
        select(Spacecraft.name, Spacecraft.id).where(Spacecraft.name.in_(wanted))
    ).all()
    found = {str(name): int(sc_id) for name, sc_id in rows}
    missing = [n for n in wanted if n not in found]
    if missing or not wanted:
        raise InvalidInputError(
            f"unknown spacecraft {missing}" if missing else "spacecraft must not be empty",
            errors=[{"field": "body.spacecraft", "message": f"unknown: {missing}"}],
        )
    return [found[n] for n in wanted]


def names_by_key(session: Session) -> dict[int, list[str]]:
    rows = session.execute(
        select(KeySpacecraft.key_id, Spacecraft.name)
        .join(Spacecraft, Spacecraft.id == KeySpacecraft.spacecraft_id)
        .order_by(KeySpacecraft.key_id, Spacecraft.name)
    ).all()
    out: dict[int, list[str]] = {}
    for key_id, name in rows:
        out.setdefault(int(key_id), []).append(str(name))
    return out


def limit(principal: Any) -> frozenset[int] | None:
    return getattr(principal, "spacecraft_ids", None)


def visible(principal: Any, spacecraft_id: int | None) -> bool:
    ids = limit(principal)
    return ids is None or spacecraft_id in ids


def check_path(principal: Any, path_params: Mapping[str, Any]) -> None:
    """404 when the path names a spacecraft the key may not see (the same answer as for a
    spacecraft that does not exist)."""
    raw = path_params.get("spacecraft_id")
    if raw is None or limit(principal) is None:
        return
    try:
        sc_id = int(raw)
    except (TypeError, ValueError):
        return  # the route's own validation answers 422
    if not visible(principal, sc_id):
        raise NotFoundError(f"spacecraft {sc_id} not found")


_SC_LABEL = re.compile(r'spacecraft_id="(\d+)"')


def filter_metrics(text: str, principal: Any) -> str:
    """For a limited key: the HELP/TYPE lines and only the samples labelled with one of its
    spacecraft."""
    ids: Collection[int] | None = limit(principal)
    if ids is None:
        return text
    out = []
    for line in text.splitlines():
        if line.startswith("#"):
            out.append(line)
            continue
        m = _SC_LABEL.search(line)
        if m and int(m.group(1)) in ids:
            out.append(line)
    return "\n".join(out) + "\n"
