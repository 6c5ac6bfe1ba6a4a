"""API key management (role admin). Keys are shown once, at creation; only hashes are kept."""

from __future__ import annotations

from fastapi import APIRouter, status

from app.api.deps import Admin, SessionDep
from app.api.problems import problem_responses
from app.api.schemas import KeyCreate, KeyCreated, KeyOut
from app.ids import Id
from app.services import auth, scopes

router = APIRouter(prefix="/keys", tags=["keys"])


@router.post(
    "",
    status_code=status.HTTP_201_CREATED,
    response_model=KeyCreated,
    summary="Create an API key",
    description="The answer holds the key itself, once. Role: admin.",
    responses=problem_responses(401, 403, 422),
)
def create_key(body: KeyCreate, session: SessionDep, _: Admin) -> KeyCreated:
    rec, key = auth.create_key(session, name=body.name, role=body.role, spacecraft=body.spacecraft)
    out = KeyOut.of(rec).model_dump()
    out["spacecraft"] = scopes.names_by_key(session).get(rec.id)
    return KeyCreated(**out, key=key)


@router.get(
    "",
    response_model=list[KeyOut],
    summary="List API keys",
    description="Names, roles and key prefixes (never the keys). Role: admin.",
    responses=problem_responses(401, 403),
)
def list_keys(session: SessionDep, _: Admin) -> list[KeyOut]:
    limited = scopes.names_by_key(session)
    return [
        KeyOut.of(k).model_copy(update={"spacecraft": limited.get(k.id)})
        for k in auth.list_keys(session)
    ]


@router.delete(
    "/{key_id}",
    response_model=KeyOut,
    summary="Revoke an API key",
    description=(
        "The key stops working at once, its dashboard sessions end; the record is kept. The "
        "last active admin key cannot be revoked (409, `reason: last-admin-key`): create "
        "another admin key first. Role: admin."
    ),
    responses=problem_responses(401, 403, 404, 409),
)
def revoke_key(key_id: Id, session: SessionDep, _: Admin) -> KeyOut:
    return KeyOut.of(auth.revoke_key(session, key_id))
