"""/api/v1/tokens: admins hand out and revoke API tokens."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException

from api.auth import create_token, find_token, revoke_token
from api.deps import Admin, Id, SessionDep
from api.models import Token
from api.schemas import TokenCreate, TokenCreated

router = APIRouter(prefix="/tokens", tags=["tokens"])


@router.post("", status_code=201, response_model=TokenCreated)
def new_token(body: TokenCreate, session: SessionDep, admin: Admin):
    secret = create_token(session, body.role, body.name, actor=admin.name)
    token = find_token(session, secret)
    session.commit()
    return TokenCreated(id=token.id, name=token.name, role=token.role, token=secret)


@router.delete("/{token_id}", status_code=204)
def delete_token(token_id: Id, session: SessionDep, admin: Admin) -> None:
    if session.get(Token, token_id) is None:
        raise HTTPException(404, f"no token {token_id}")
    revoke_token(session, token_id, actor=admin.name)
    session.commit()
