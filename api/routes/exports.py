"""/api/v1/exports: datasets of accepted episodes, built by a worker, pulled over REST."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse
from sqlalchemy import func, select

from api.deps import Exporter, Id, Page, PageSize, Reader, SessionDep, StorageDep
from api.exports import select_episodes
from api.lifecycle import Conflict
from api.models import AuditEvent, Export
from api.schemas import ExportCreate, ExportPublic, ExportsPublic
from api.serialize import export_public
from workers.queue import send_export

router = APIRouter(prefix="/exports", tags=["exports"])


@router.post("", status_code=202, response_model=ExportPublic,
             responses={409: {"description": "an episode that may not be exported"}})
def create_export(body: ExportCreate, request: Request, session: SessionDep, token: Exporter):
    try:
        episodes = select_episodes(session, token.role, body.episode_ids, body.filter.status, body.filter.task,
                                   body.filter.instrument)
    except Conflict as e:
        raise HTTPException(409, str(e)) from None
    except LookupError as e:
        raise HTTPException(404, str(e)) from None
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    export = Export(name=body.name or f"{body.format}-{len(episodes)}-episodes", format=body.format,
                    camera_motion=body.camera_motion, episode_ids=[e.id for e in episodes], created_by=token.name)
    session.add(export)
    session.flush()
    session.add(AuditEvent(actor=token.name, action="export", detail={
        "export": export.id, "format": body.format, "camera_motion": body.camera_motion,
        "episodes": export.episode_ids}))
    session.commit()
    try:
        send_export(request.app.state.celery, export.id)
    except Exception:  # kept queued in the database: the workers' recovery sends it
        pass
    return export_public(export)


@router.get("", response_model=ExportsPublic)
def list_exports(session: SessionDep, _: Reader, page: Page = 1, page_size: PageSize = 50):
    total = session.scalar(select(func.count()).select_from(Export))
    rows = session.scalars(select(Export).order_by(Export.id.desc()).offset((page - 1) * page_size).limit(page_size))
    return ExportsPublic(items=[export_public(e) for e in rows], total=total, page=page, page_size=page_size)


@router.get("/{export_id}", response_model=ExportPublic)
def get_export(export_id: Id, session: SessionDep, _: Reader):
    return export_public(_export(session, export_id))


@router.get("/{export_id}/archive", response_class=FileResponse)
def get_archive(export_id: Id, session: SessionDep, storage: StorageDep, _: Reader):
    """The dataset as one .tar; HTTP Range resumes an interrupted download."""
    export = _built(session, export_id)
    return FileResponse(storage.export_dir(export.id) / "dataset.tar", media_type="application/x-tar",
                        filename=f"{export.name}.tar")


@router.get("/{export_id}/files/{path:path}", response_class=FileResponse)
def get_file(export_id: Id, path: str, session: SessionDep, storage: StorageDep, _: Reader):
    """One file of the dataset by its path inside it, e.g. `meta/info.json`."""
    export = _built(session, export_id)
    target = storage.export_file(export.id, path)
    if target is None:
        raise HTTPException(404, f"export {export_id} has no file {path!r}; its files are listed in its manifest")
    return FileResponse(target)


def _export(session, export_id: int) -> Export:
    export = session.get(Export, export_id)
    if export is None:
        raise HTTPException(404, f"no export {export_id}")
    return export


def _built(session, export_id: int) -> Export:
    export = _export(session, export_id)
    if export.status != "built":
        raise HTTPException(409, f"export {export_id} is {export.status}; wait until it is built")
    return export
