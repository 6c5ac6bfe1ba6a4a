"""The current bias, read in O(1) of the history: the ``current_bias`` slots
(app.db.current_models) are moved forward in the transaction that stores an estimate, read by
one query, and rebuilt from ``estimates`` by ``magbias rebuild-current``.

The rule is that of app.services.estimates: per axis, the latest accepted estimate valid on
that axis; the other result fields come from the latest accepted estimate; "latest" is the
greatest (epoch, id). Estimates are never changed once stored (only ``job_id`` may become
NULL when its job is deleted), so the slots only move when an estimate is added.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Sequence
from typing import Any

from sqlalchemy import JSON, bindparam, case, delete, select, type_coerce
from sqlalchemy.orm import Session

from app.db.current_models import CURRENT_SLOTS, CurrentBiasSlot
from app.db.jobs_models import Estimate
from app.db.models import Spacecraft
from app.db.session import is_postgres
from calib_core import unix_to_iso

_AXIS_SLOTS = CURRENT_SLOTS[1:]


def _takes_over(epoch_unix: float, estimate_id: int, slot: CurrentBiasSlot | None) -> bool:
    return slot is None or (epoch_unix, estimate_id) > (slot.epoch_unix, slot.estimate_id)


def advance(session: Session, spacecraft_id: int, rows: Sequence[Estimate]) -> None:
    """Move the slots of a spacecraft to the newly stored (flushed) ``rows`` where they are
    later than the slot's estimate. Called by the transaction that stores them, which holds
    the spacecraft's write lock."""
    accepted = [r for r in rows if r.accepted]
    if not accepted:
        return
    slots = {
        s.slot: s
        for s in session.execute(
            select(CurrentBiasSlot).where(CurrentBiasSlot.spacecraft_id == spacecraft_id)
        ).scalars()
    }
    for r in accepted:
        for name, ok in zip(CURRENT_SLOTS, (True, *r.valid_axes), strict=True):
            if not ok or not _takes_over(r.epoch_unix, r.id, slots.get(name)):
                continue
            slot = slots.get(name)
            if slot is None:
                slot = CurrentBiasSlot(spacecraft_id=spacecraft_id, slot=name)
                session.add(slot)
                slots[name] = slot
            slot.estimate_id, slot.epoch_unix = r.id, float(r.epoch_unix)
    session.flush()


def rebuild(session: Session, spacecraft_ids: Collection[int] | None = None) -> int:
    """Recompute the slots from ``estimates`` (all spacecraft, or these); returns the number
    of slots written. Streams the accepted estimates newest first: the first one seen for a
    slot fills it. Holds the spacecraft rows' write locks (PostgreSQL; SQLite: the caller's
    writer transaction) so that no estimate is stored meanwhile."""
    lock = select(Spacecraft.id).with_for_update()
    d = delete(CurrentBiasSlot)
    q = (
        select(Estimate.id, Estimate.spacecraft_id, Estimate.epoch_unix, Estimate.valid_axes)
        .where(Estimate.accepted.is_(True))
        .order_by(Estimate.spacecraft_id, Estimate.epoch_unix.desc(), Estimate.id.desc())
    )
    if spacecraft_ids is not None:
        d = d.where(CurrentBiasSlot.spacecraft_id.in_(list(spacecraft_ids)))
        q = q.where(Estimate.spacecraft_id.in_(list(spacecraft_ids)))
        lock = lock.where(Spacecraft.id.in_(list(spacecraft_ids)))
    if is_postgres(session):
        session.execute(lock).all()
    session.execute(d)
    seen: set[tuple[int, str]] = set()
    for est_id, sc_id, epoch, valid in session.execute(q.execution_options(yield_per=1000)):
        for name, ok in zip(CURRENT_SLOTS, (True, *valid), strict=True):
            if ok and (sc_id, name) not in seen:
                seen.add((sc_id, name))
                session.add(
                    CurrentBiasSlot(
                        spacecraft_id=sc_id, slot=name, estimate_id=est_id, epoch_unix=epoch
                    )
                )
    session.flush()
    return len(seen)


def _slot_query() -> Any:
    """The slots of the spacecraft ``:ids`` (an expanding parameter) joined to their
    estimates (the full result only for the ``latest`` slot)."""
    result = type_coerce(
        case((CurrentBiasSlot.slot == "latest", Estimate.result), else_=None), JSON
    )
    return (
        select(
            CurrentBiasSlot.spacecraft_id,
            CurrentBiasSlot.slot,
            Estimate.id,
            Estimate.job_id,
            Estimate.method,
            Estimate.epoch_unix,
            Estimate.bias_nT,
            Estimate.sigma_nT,
            Estimate.alert,
            result.label("result"),
        )
        .join(Estimate, Estimate.id == CurrentBiasSlot.estimate_id)
        .where(CurrentBiasSlot.spacecraft_id.in_(bindparam("ids", expanding=True)))
    )


#: built once: the read of the current bias is the most frequent query of the API
_SLOT_QUERY = _slot_query()


def _slot_rows(session: Session, spacecraft_ids: Iterable[int]) -> Sequence[Any]:
    """The slot rows of these spacecraft (one query, Core: no ORM entities)."""
    return session.connection().execute(_SLOT_QUERY, {"ids": list(spacecraft_ids)}).all()


def _compose(spacecraft_id: int, by_slot: dict[str, Any]) -> dict[str, Any]:
    """The current-bias document of app.services.estimates.current_bias."""
    latest = by_slot["latest"]
    out = dict(latest.result)
    bias, sigma = list(latest.bias_nT), list(latest.sigma_nT)
    valid = [False, False, False]
    sources: list[dict[str, Any] | None] = []
    for i, name in enumerate(_AXIS_SLOTS):
        src = by_slot.get(name)
        if src is None:
            sources.append(None)
            continue
        bias[i], sigma[i], valid[i] = src.bias_nT[i], src.sigma_nT[i], True
        sources.append(
            {"estimate_id": src.id, "epoch": unix_to_iso(src.epoch_unix), "method": src.method}
        )
    out.update(
        bias_nT=bias,
        sigma_nT=sigma,
        valid_axes=valid,
        axis_sources=sources,
        estimate_id=latest.id,
        job_id=latest.job_id,
        alert=latest.alert,
        spacecraft_id=spacecraft_id,
    )
    return out


def _version(by_slot: dict[str, Any]) -> tuple[object, ...]:
    """What determines the document: the slots' estimates (ids, and the job id that may be
    cleared), estimates being immutable otherwise."""
    return tuple(
        None if (r := by_slot.get(name)) is None else (r.id, r.job_id) for name in CURRENT_SLOTS
    )


def read_many(session: Session, spacecraft_ids: Collection[int]) -> dict[int, dict[str, Any]]:
    """The current-bias document of each of these spacecraft that has an accepted estimate
    (one query)."""
    grouped: dict[int, dict[str, Any]] = {}
    for r in _slot_rows(session, spacecraft_ids):
        grouped.setdefault(int(r.spacecraft_id), {})[r.slot] = r
    return {sc: _compose(sc, slots) for sc, slots in grouped.items() if "latest" in slots}


def read_one(
    session: Session, spacecraft_id: int
) -> tuple[dict[str, Any], tuple[object, ...]] | None:
    """(document, version) of one spacecraft (one query); None without an accepted estimate.
    The version changes whenever the document does."""
    slots = {r.slot: r for r in _slot_rows(session, [spacecraft_id])}
    if "latest" not in slots:
        return None
    return _compose(spacecraft_id, slots), _version(slots)


def rebuild_current_cli(say: Callable[[str], None]) -> int:
    """``magbias rebuild-current``: migrate if needed, recompute every spacecraft's slots."""
    from app.db.migrate import upgrade_head
    from app.db.session import engine_for, make_sessionmaker, write_session
    from app.settings import get_settings

    settings = get_settings()
    upgrade_head(settings.database_url)
    engine = engine_for(settings)
    try:
        with write_session(make_sessionmaker(engine)) as session:
            n = rebuild(session)
            session.commit()
        say(f"current bias rebuilt: {n} slots")
    finally:
        engine.dispose()
    return 0
