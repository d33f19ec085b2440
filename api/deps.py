"""Dependencies the routes share: settings, a database session, storage, the caller's token."""

from __future__ import annotations

import hmac
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Query, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from sqlalchemy.orm import Session

from api.auth import allows, find_token
from api.config import Settings
from api.db import session_factory
from api.models import Token
from api.storage import Storage


MAX_ID = 2**31 - 1  # ids and frame numbers fit PostgreSQL's and SQLite's integers

Id = Annotated[int, Path(ge=1, le=MAX_ID)]
FrameIndex = Annotated[int, Path(ge=0, le=MAX_ID, description="counted from the episode's first frame")]
Page = Annotated[int, Query(ge=1, le=1_000_000)]
PageSize = Annotated[int, Query(ge=1, le=500)]


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


async def get_db(settings: SettingsDep) -> AsyncIterator[Session]:
    """A session per request; database errors become 503 in api.main's exception handler.

    Async so that closing it (returning its connection) needs no threadpool thread: under
    load, requests waiting for a thread while holding connections starve the pool.
    """
    session = session_factory(settings.database)()
    try:
        yield session
    finally:
        session.close()


SessionDep = Annotated[Session, Depends(get_db)]


def get_storage(settings: SettingsDep) -> Storage:
    return Storage(settings.data_dir)


StorageDep = Annotated[Storage, Depends(get_storage)]

_bearer = HTTPBearer(auto_error=False, description="an API token from `surgvil-label token create`")


SESSION_COOKIE, CSRF_COOKIE, CSRF_HEADER = "svl_session", "svl_csrf", "X-CSRF-Token"
SAFE_METHODS = ("GET", "HEAD", "OPTIONS")


def get_token(request: Request, session: SessionDep,
              credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]) -> Token:
    """The caller's token: a Bearer header, or the browser's session cookie (then CSRF-checked)."""
    if credentials is not None:
        secret = credentials.credentials
    elif request.cookies.get(SESSION_COOKIE):
        secret = request.cookies[SESSION_COOKIE]
        if request.method not in SAFE_METHODS and not _csrf_ok(request):
            raise HTTPException(403, f"missing or wrong {CSRF_HEADER} header; reload the page")
    else:
        raise HTTPException(401, "send an API token: 'Authorization: Bearer <token>', or log in at /login",
                            headers={"WWW-Authenticate": "Bearer"})
    token = find_token(session, secret)
    session.commit()  # ends the read: the connection goes back to the pool until the route needs one
    if token is None:
        raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
    return token


def _csrf_ok(request: Request) -> bool:
    """Double submit: a script of this site can read the CSRF cookie and echo it; another site cannot."""
    cookie, header = request.cookies.get(CSRF_COOKIE, ""), request.headers.get(CSRF_HEADER, "")
    return bool(cookie) and hmac.compare_digest(cookie, header)


def require(action: str):
    """A dependency that lets the request through only for a token whose role allows `action`."""

    def check(token: Annotated[Token, Depends(get_token)]) -> Token:
        if not allows(token.role, action):
            raise HTTPException(403, f"a {token.role} token may not {action}; ask an admin for a token that may")
        return token

    check.action = action  # what a route needs, for the test that walks every route
    return check


Reader = Annotated[Token, Depends(require("read"))]
Uploader = Annotated[Token, Depends(require("upload"))]
Reviewer = Annotated[Token, Depends(require("review"))]
Relabeler = Annotated[Token, Depends(require("relabel"))]
Exporter = Annotated[Token, Depends(require("export"))]
Admin = Annotated[Token, Depends(require("admin"))]
