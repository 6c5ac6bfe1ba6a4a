"""API keys and roles.

A key is ``mbk_`` followed by 32 random bytes (``secrets.token_urlsafe``); only its sha256 is
stored (the key has 256 bits of entropy, so a fast unsalted hash is safe). Roles are ordered:
admin ⊃ operator ⊃ viewer.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import logging
import os
import secrets
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sqlalchemy import bindparam, func, select, update
from sqlalchemy.exc import OperationalError
from sqlalchemy.orm import Session, sessionmaker

from app.db.models import ApiKey, UiSession
from app.db.oploop_models import KeySpacecraft
from app.db.types import utcnow
from app.errors import (
    ConflictError,
    ForbiddenError,
    InvalidInputError,
    NotFoundError,
    UnauthorizedError,
)
from app.text_rules import require_name

from . import audit, scopes

KEY_PREFIX = "mbk_"
ROLES: tuple[str, ...] = ("viewer", "operator", "admin")
_RANK = {r: i for i, r in enumerate(ROLES)}
BOOTSTRAP_KEY_NAME = "bootstrap-admin"
BOOTSTRAP_KEY_FILE = "magbias-admin.key"
#: ``last_used_at`` of a key is written at most this often (seconds) per key
LAST_USED_RESOLUTION_S = 60.0
_log = logging.getLogger("magbias.auth")


class LastAdminKeyError(ConflictError):
    slug = "last-admin-key"
    title = "Last admin key"


@dataclass(frozen=True)
class Principal:
    """The authenticated caller."""

    key_id: int
    name: str
    role: str
    #: the spacecraft the key is limited to (app.services.scopes); None: the whole fleet
    spacecraft_ids: frozenset[int] | None = None

    def allows(self, role: str) -> bool:
        return _RANK[self.role] >= _RANK[role]


def hash_key(key: str) -> str:
    return hashlib.sha256(key.encode("utf-8")).hexdigest()


def generate_key() -> str:
    return KEY_PREFIX + secrets.token_urlsafe(32)


def create_key(
    session: Session, *, name: str, role: str, spacecraft: Sequence[str] | None = None
) -> tuple[ApiKey, str]:
    """Store a new key; returns the record and the key (shown once, never stored).
    ``spacecraft``: names the key is limited to (app.services.scopes)."""
    if role not in _RANK:
        raise InvalidInputError(
            f"unknown role {role!r}; use one of {list(ROLES)}",
            errors=[{"field": "role", "message": f"must be one of {list(ROLES)}"}],
        )
    require_name(name)
    limited = scopes.resolve_names(session, spacecraft, role) if spacecraft is not None else []
    key = generate_key()
    rec = ApiKey(name=name, role=role, prefix=key[:10], key_sha256=hash_key(key))
    session.add(rec)
    session.flush()
    session.add_all(KeySpacecraft(key_id=rec.id, spacecraft_id=i) for i in limited)
    session.commit()
    return rec, key


def active_key(session: Session, key: str | None) -> ApiKey:
    """The record of an active bearer key; UnauthorizedError if missing, unknown or revoked."""
    if not key:
        raise UnauthorizedError("an API key is required: send 'Authorization: Bearer <key>'")
    rec = session.execute(
        select(ApiKey).where(ApiKey.key_sha256 == hash_key(key))
    ).scalar_one_or_none()
    if rec is None or rec.revoked_at is not None:
        raise UnauthorizedError("unknown or revoked API key")
    return rec


def principal_of(session: Session, rec: ApiKey) -> Principal:
    """The caller of an active key, with the spacecraft it is limited to (app.services.scopes)."""
    return Principal(
        key_id=rec.id,
        name=rec.name,
        role=rec.role,
        spacecraft_ids=scopes.spacecraft_of_key(session, rec.id),
    )


def authenticate(session: Session, key: str | None) -> Principal:
    """The principal of a bearer key; UnauthorizedError if missing, unknown or revoked."""
    return principal_of(session, active_key(session, key))


def record_use(factory: sessionmaker[Session], rec: ApiKey) -> None:
    """Set ``last_used_at`` of ``rec`` to now, at most every LAST_USED_RESOLUTION_S (so that
    most requests write nothing). A database too busy to take the write skips it."""
    _record_use(factory, rec.id, rec.last_used_at)


def _record_use(factory: sessionmaker[Session], key_id: int, last: dt.datetime | None) -> None:
    from app.db.session import write_session

    now = utcnow()
    if last is not None and (now - last).total_seconds() < LAST_USED_RESOLUTION_S:
        return
    try:
        with write_session(factory) as s:
            s.execute(update(ApiKey).where(ApiKey.id == key_id).values(last_used_at=now))
            s.commit()
    except OperationalError as exc:  # never fail a request for its bookkeeping
        _log.warning("last use of key %s not recorded: %s", key_id, exc.__class__.__name__)


#: the key (by hash) joined with its spacecraft: one row per spacecraft the key is limited to,
#: or one with a NULL spacecraft; built once (its compiled form is cached by SQLAlchemy)
_KEY_QUERY = (
    select(
        ApiKey.id,
        ApiKey.name,
        ApiKey.role,
        ApiKey.revoked_at,
        ApiKey.last_used_at,
        KeySpacecraft.spacecraft_id,
    )
    .outerjoin(KeySpacecraft, KeySpacecraft.key_id == ApiKey.id)
    .where(ApiKey.key_sha256 == bindparam("key_sha256"))
)

#: bumped when a key is revoked (keys are otherwise immutable): every cached principal of this
#: process read before the bump is discarded
_generation = [0]


def keys_changed() -> None:
    """Invalidate every :class:`KeyCache` of this process (call after the change committed)."""
    _generation[0] += 1


class KeyCache:
    """Principals of recently seen keys, by key hash, for ``ttl_s`` seconds (0: no cache).

    A revocation committed by this process empties it at once
    (:func:`keys_changed`); one made by another process (another ``magbias serve``, the
    ``magbias apikey revoke`` command) takes effect here within ``ttl_s``. Unknown and revoked
    keys are never cached. ``ttl_s`` stays under LAST_USED_RESOLUTION_S, so each key's last use
    is still recorded to the minute."""

    MAX_ENTRIES = 4096

    def __init__(self, ttl_s: float) -> None:
        self.ttl_s = min(float(ttl_s), LAST_USED_RESOLUTION_S)
        self._entries: dict[str, tuple[Principal, float, int]] = {}
        self._lock = threading.Lock()

    def get(self, key: str | None) -> Principal | None:
        """The cached principal of ``key``, or None (look it up)."""
        if not key or self.ttl_s <= 0:
            return None
        found = self._entries.get(hash_key(key))
        if found is None:
            return None
        principal, expires, generation = found
        if generation != _generation[0] or time.monotonic() >= expires:
            return None
        return principal

    def put(self, key_sha256: str, principal: Principal, generation: int) -> None:
        """Keep ``principal``, read while the generation was ``generation``."""
        if self.ttl_s <= 0:
            return
        with self._lock:
            if len(self._entries) >= self.MAX_ENTRIES:
                self._entries.clear()
            self._entries[key_sha256] = (principal, time.monotonic() + self.ttl_s, generation)


def authenticate_request(
    factory: sessionmaker[Session],
    key: str | None,
    cache: KeyCache | None = None,
    read_factory: sessionmaker[Session] | None = None,
) -> Principal:
    """:func:`authenticate` in a short connection of its own, recording the key's last use.

    One query (the key joined with its spacecraft), unless ``cache`` holds the key; see
    :class:`KeyCache` for when a revocation takes effect. ``read_factory``: sessions for the
    lookup (app.db.session.make_read_sessionmaker; default ``factory``, which records the
    use)."""
    if not key:
        raise UnauthorizedError("an API key is required: send 'Authorization: Bearer <key>'")
    if cache is not None and (hit := cache.get(key)) is not None:
        return hit
    generation = _generation[0]  # before the read: a revocation committed after it discards it
    digest = hash_key(key)
    with (read_factory or factory)() as session:
        rows = session.connection().execute(_KEY_QUERY, {"key_sha256": digest}).all()
    if not rows or rows[0].revoked_at is not None:
        raise UnauthorizedError("unknown or revoked API key")
    first = rows[0]
    limited = frozenset(int(r.spacecraft_id) for r in rows if r.spacecraft_id is not None)
    principal = Principal(
        key_id=int(first.id), name=first.name, role=first.role, spacecraft_ids=limited or None
    )
    _record_use(factory, principal.key_id, first.last_used_at)
    if cache is not None:
        cache.put(digest, principal, generation)
    return principal


def require(principal: Principal, role: str) -> Principal:
    if not principal.allows(role):
        raise ForbiddenError(
            f"this call needs the {role!r} role; key {principal.name!r} has {principal.role!r}"
        )
    return principal


def list_keys(session: Session) -> list[ApiKey]:
    return list(session.execute(select(ApiKey).order_by(ApiKey.id)).scalars())


def revoke_key(session: Session, key_id: int, *, force: bool = False) -> ApiKey:
    """Revoke a key (its dashboard sessions end with it). The last active admin key is kept
    (LastAdminKeyError, 409) unless ``force``: without it nobody could manage keys any more.
    Call in a writer session (on PostgreSQL the active admin rows are locked)."""
    rec = session.get(ApiKey, key_id)
    if rec is None:
        raise NotFoundError(f"API key {key_id} not found")
    if rec.revoked_at is not None:
        return rec
    if rec.role == "admin" and not force:
        q = select(ApiKey.id).where(ApiKey.role == "admin", ApiKey.revoked_at.is_(None))
        if session.get_bind().dialect.name == "postgresql":
            q = q.with_for_update()
        others = [i for i in session.execute(q).scalars() if i != rec.id]
        if not others:
            raise LastAdminKeyError(
                f"API key {key_id} is the last active admin key; create another admin key "
                "before revoking it (the command line can force it: "
                "'magbias apikey revoke --force')",
                extra={"key_id": key_id, "reason": "last-admin-key"},
            )
    rec.revoked_at = utcnow()
    end_key_sessions(session, rec.id)
    session.commit()
    keys_changed()
    return rec


def end_key_sessions(session: Session, key_id: int) -> None:
    """End every open dashboard session of a key (no commit)."""
    session.execute(
        update(UiSession)
        .where(UiSession.key_id == key_id, UiSession.ended_at.is_(None))
        .values(ended_at=utcnow())
    )


def has_admin_key(session: Session) -> bool:
    n = session.execute(
        select(func.count())
        .select_from(ApiKey)
        .where(ApiKey.role == "admin", ApiKey.revoked_at.is_(None))
    ).scalar_one()
    return bool(n)


def ensure_bootstrap_admin(session: Session, key_file: Path | None = None) -> str | None:
    """If no active admin key exists, create ``bootstrap-admin``, write it to ``key_file``
    (default ``./magbias-admin.key``, mode 0600) and return it; else None."""
    if has_admin_key(session):
        return None
    _, key = create_key(session, name=BOOTSTRAP_KEY_NAME, role="admin")
    path = Path(key_file) if key_file is not None else Path.cwd() / BOOTSTRAP_KEY_FILE
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, (key + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return key


def revoke_api_key_cli(
    key_id: int, *, force: bool, say: Callable[[str], None], warn: Callable[[str], None]
) -> int:
    """``magbias apikey revoke ID [--force]``: ``say`` the outcome, ``warn`` an error."""
    from app.db.session import engine_for, make_sessionmaker, write_session
    from app.settings import get_settings

    engine = engine_for(get_settings())
    try:
        with write_session(make_sessionmaker(engine)) as session:
            try:
                rec = revoke_key(session, key_id, force=force)
            except (NotFoundError, LastAdminKeyError) as exc:
                warn(f"error: {exc.detail}")
                return 1
            say(f"revoked {rec.role} key {rec.name!r} (id {rec.id})")
    finally:
        engine.dispose()
    return 0


def create_api_key_cli(
    name: str, role: str, say: Callable[[str], None], spacecraft: Sequence[str] | None = None
) -> int:
    """``magbias apikey create``: migrate if needed, create the key with its audit entry
    (action ``key.create``, route ``magbias apikey create``, by ``cli:<OS user>`` from the
    host name: no key made the call), ``say`` it on the last line."""
    import getpass
    import socket
    from types import SimpleNamespace

    from app.db.migrate import upgrade_head
    from app.db.session import engine_for, make_sessionmaker, write_session
    from app.settings import get_settings

    settings = get_settings()
    upgrade_head(settings.database_url)
    engine = engine_for(settings)
    try:
        with write_session(make_sessionmaker(engine)) as session:
            rec, key = create_key(session, name=name, role=role, spacecraft=spacecraft)
            audit.record(
                session,
                principal=SimpleNamespace(key_id=None, name=f"cli:{getpass.getuser()}", role=None),
                method="CLI",
                route=audit.CLI_APIKEY_CREATE,
                status=0,
                path_params={},
                answer_ids={"id": rec.id},
                client=socket.gethostname(),
                request_id=None,
            )
            created = rec.created_at.astimezone(dt.UTC).isoformat(timespec="seconds")
            say(f"created {rec.role} key {rec.name!r} (id {rec.id}, {created}); keep it secret:")
            say(key)
    finally:
        engine.dispose()
    return 0
