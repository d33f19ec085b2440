"""API tokens: random secrets handed out once, stored only as their SHA-256, each with one role."""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from api.models import AuditEvent, Role, Token, utcnow

PREFIX = "svl_"

# What each role may do besides reading; admin may do everything. Relabelling (a rerun, with or
# without a new target) is the uploader's and the reviewer's: the reviewer is who sees the wrong
# instrument fitted.
ALLOWED = {
    Role.uploader: {"read", "upload", "relabel"},
    Role.reviewer: {"read", "review", "relabel"},
    Role.consumer: {"read", "export"},
}


def allows(role: str, action: str) -> bool:
    return role == Role.admin or action in ALLOWED.get(Role(role), set())


def hash_secret(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def create_token(session: Session, role: str, name: str, actor: str = "cli") -> str:
    """Stores a new token and returns its secret, which is shown this once."""
    try:
        role = Role(role)
    except ValueError:
        raise ValueError(f"unknown role {role!r}; choose one of {', '.join(r.value for r in Role)}") from None
    if not name.strip():
        raise ValueError("a token needs a name saying who or what uses it")
    secret = PREFIX + secrets.token_urlsafe(32)
    token = Token(name=name.strip(), role=role, secret_hash=hash_secret(secret))
    session.add(token)
    session.flush()
    session.add(AuditEvent(actor=actor, action="token", detail={"created": token.id, "name": token.name, "role": role}))
    return secret


def find_token(session: Session, secret: str) -> Token | None:
    token = session.scalar(select(Token).where(Token.secret_hash == hash_secret(secret)))
    return token if token is not None and token.revoked_at is None else None


def revoke_token(session: Session, token_id: int, actor: str) -> None:
    token = session.get(Token, token_id)
    if token is None:
        raise ValueError(f"no token {token_id}")
    token.revoked_at = utcnow()
    session.add(AuditEvent(actor=actor, action="token", detail={"revoked": token_id, "name": token.name}))


def has_admin(session: Session) -> bool:
    return session.scalar(select(Token.id).where(Token.role == Role.admin, Token.revoked_at.is_(None))) is not None
