"""The FastAPI application: `create_app(settings)` (`uvicorn --factory api.main:create_app`)."""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import APIRouter, FastAPI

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
    return app
