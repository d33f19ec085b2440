"""/healthz: are the database, the broker and the data folder reachable?"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from sqlalchemy import text

from api.db import engine_for
from api.schemas import Health
from api.storage import Storage

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}})
async def healthz(request: Request):
    settings = request.app.state.settings
    checks = await run_in_threadpool(_checks, request.app.state.celery, settings)
    healthy = all(v == "ok" for v in checks.values())
    body = Health(status="ok" if healthy else "degraded", **checks)
    return JSONResponse(body.model_dump(), status_code=200 if healthy else 503)


def _checks(celery, settings) -> dict[str, str]:
    return {"database": _check(lambda: engine_for(settings.database).connect().close()),
            "broker": _check(lambda: _ping_broker(celery)),
            "storage": "ok" if Storage(settings.data_dir).writable() else f"{settings.data_dir} is not writable"}


def _ping_broker(celery) -> None:
    with celery.connection_for_write() as connection:
        connection.ensure_connection(max_retries=1, timeout=2)


def _check(probe) -> str:
    try:
        probe()
        return "ok"
    except Exception as e:  # the reason, whatever raised it, is what an operator needs
        return f"unreachable: {type(e).__name__}: {e}"[:300]
