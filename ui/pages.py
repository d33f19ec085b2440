"""The browser pages: login, episode list, upload form, review page. Their scripts call the REST API.

The browser authenticates with a session cookie holding its API token (HttpOnly,
SameSite=Strict, Secure over HTTPS); state-changing requests also carry the CSRF token.
"""

from __future__ import annotations

import secrets
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Depends, Form, HTTPException, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates

from api.auth import allows, find_token
from api.deps import CSRF_COOKIE, SESSION_COOKIE, SessionDep
from api.models import Episode, Token

HERE = Path(__file__).parent
templates = Jinja2Templates(directory=HERE / "templates")
static = StaticFiles(directory=HERE / "static")
router = APIRouter(include_in_schema=False)
SESSION_SECONDS = 12 * 3600


class LoginNeeded(Exception):
    def __init__(self, path: str):
        self.path = path


def page_token(request: Request, session: SessionDep) -> Token:
    token = find_token(session, request.cookies.get(SESSION_COOKIE, "")) if request.cookies.get(SESSION_COOKIE) else None
    if token is None:
        raise LoginNeeded(request.url.path)
    return token


PageToken = Annotated[Token, Depends(page_token)]


def login_redirect(request: Request, error: LoginNeeded) -> Response:
    return RedirectResponse(f"/login?next={error.path}", status_code=303)


@router.get("/login", response_class=HTMLResponse)
def login_page(request: Request, next: str = "/", error: str = ""):
    csrf = request.cookies.get(CSRF_COOKIE) or secrets.token_urlsafe(24)
    response = templates.TemplateResponse(request, "login.html", {"next": _local(next), "error": error, "csrf": csrf})
    _set_csrf(request, response, csrf)
    return response


@router.post("/login")
def login(request: Request, session: SessionDep, token: Annotated[str, Form()], csrf: Annotated[str, Form()],
          next: Annotated[str, Form()] = "/"):
    if not secrets.compare_digest(csrf, request.cookies.get(CSRF_COOKIE, "")):
        raise HTTPException(403, "the login form expired; reload the page")
    if find_token(session, token.strip()) is None:
        return RedirectResponse(f"/login?next={_local(next)}&error=unknown+or+revoked+token", status_code=303)
    response = RedirectResponse(_local(next), status_code=303)
    response.set_cookie(SESSION_COOKIE, token.strip(), max_age=SESSION_SECONDS, httponly=True, samesite="strict",
                        secure=request.url.scheme == "https")
    _set_csrf(request, response, secrets.token_urlsafe(24))  # a fresh one for the session
    return response


@router.post("/logout")
def logout(request: Request, csrf: Annotated[str, Form()]):
    if not secrets.compare_digest(csrf, request.cookies.get(CSRF_COOKIE, "")):
        raise HTTPException(403, "the form expired; reload the page")
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE)
    return response


@router.get("/", response_class=HTMLResponse)
def episodes_page(request: Request, token: PageToken):
    return templates.TemplateResponse(request, "episodes.html", _context(request, token))


@router.get("/upload", response_class=HTMLResponse)
def upload_page(request: Request, token: PageToken):
    return templates.TemplateResponse(request, "upload.html", _context(request, token))


@router.get("/episodes/{episode_id}", response_class=HTMLResponse)
def review_page(episode_id: int, request: Request, session: SessionDep, token: PageToken):
    if session.get(Episode, episode_id) is None:
        raise HTTPException(404, f"no episode {episode_id}")
    return templates.TemplateResponse(request, "review.html", {**_context(request, token), "episode_id": episode_id,
                                                               "may_relabel": allows(token.role, "relabel")})


def _context(request: Request, token: Token) -> dict:
    return {"user": token.name, "role": token.role, "csrf": request.cookies.get(CSRF_COOKIE, "")}


def _set_csrf(request: Request, response: Response, value: str) -> None:
    # Readable by the page's scripts (they echo it in a header), sent to this site only.
    response.set_cookie(CSRF_COOKIE, value, max_age=SESSION_SECONDS, httponly=False, samesite="strict",
                        secure=request.url.scheme == "https")


def _local(path: str) -> str:
    """Only paths on this site: `next=https://elsewhere` must not redirect there."""
    return path if path.startswith("/") and not path.startswith("//") else "/"
