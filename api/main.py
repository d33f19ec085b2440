"""The FastAPI application: `create_app(settings)` (`uvicorn --factory api.main:create_app`)."""

from __future__ import annotations

from contextlib import asynccontextmanager

import anyio

from fastapi import APIRouter, FastAPI, Request
from fastapi.responses import JSONResponse
from sqlalchemy.exc import InterfaceError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout

from api.config import Settings, get_settings
from api.db import migrate
from api.routes import episodes, exports, health, tokens, videos
from api.schemas import ERRORS
from api.storage import Storage
from ui import pages


def create_app(settings: Settings | None = None, viewer=None) -> FastAPI:
    """The API and the pages; `viewer` is the 3D review view (ui.viewer.EpisodeViewer) when one runs."""
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        from workers.celery_app import ensure_broker_folders

        migrate(settings.database)
        ensure_broker_folders(settings)
        Storage(settings.data_dir).clear_partial_uploads()  # left by a process stopped mid-upload
        yield

    from workers.celery_app import make_celery

    app = FastAPI(title="surgvil-label", version="0.1.0", lifespan=lifespan,
                  description="Weak robot-action labels from surgical video: upload, label, review, export.")
    app.state.settings = settings
    app.state.celery = make_celery(settings)
    app.state.viewer = viewer
    v1 = APIRouter(prefix="/api/v1", responses=ERRORS)
    for module in (videos, episodes, exports, tokens):
        v1.include_router(module.router)
    app.include_router(v1)
    app.include_router(health.router)
    app.include_router(pages.router)
    app.mount("/static", pages.static, name="static")
    app.add_exception_handler(pages.LoginNeeded, pages.login_redirect)
    app.add_middleware(RequestLimit, limit=REQUESTS_IN_FLIGHT)
    for error in (OperationalError, InterfaceError, PoolTimeout):
        app.add_exception_handler(error, _database_unavailable)
    return app


# Below both the threadpool (40) and the connection pool (api.db.POOL, 60): a request holds
# its connection across FastAPI's thread hops (route, then response validation), so with
# more requests inside than connections, they wait on each other until the pool times out.
REQUESTS_IN_FLIGHT = 30


class RequestLimit:
    """ASGI middleware: at most `limit` requests inside the app at once; the rest wait at the door.

    Uploads pass: they hold no connection while their body streams in, and a long upload
    must not keep a reader out.
    """

    def __init__(self, app, limit: int):
        self.app, self.limit, self.limiter = app, limit, None

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or (scope["method"], scope["path"]) == ("POST", "/api/v1/videos"):
            return await self.app(scope, receive, send)
        if self.limiter is None:  # made inside the running loop, which anyio needs
            self.limiter = anyio.CapacityLimiter(self.limit)
        async with self.limiter:
            await self.app(scope, receive, send)


async def _database_unavailable(request: Request, error: Exception) -> JSONResponse:
    """503 with the reason, for any route: the service recovers by itself once the database answers."""
    reason = str(getattr(error, "orig", None) or error).strip().splitlines()[0][:200]
    busy = isinstance(error, PoolTimeout) or "locked" in reason
    state = "busy" if busy else "unreachable"
    return JSONResponse({"detail": f"the database is {state} ({reason}); try again shortly"}, status_code=503,
                        headers={"Retry-After": "5"})
