"""/api/v1/videos: upload, list, show, delete, add episodes."""

from __future__ import annotations

from fastapi import APIRouter, HTTPException, Request
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import func, select

from api.deps import Id, Page, PageSize, Reader, SessionDep, SettingsDep, StorageDep, Uploader
from api.models import Video
from api.queueing import mark_queued, queue_episodes, send_runs
from api.schemas import EpisodesCreate, EpisodePublic, VideoPublic, VideosPublic
from api.serialize import episode_public, video_public
from api.uploads import UploadError, receive_upload
from api.videos import add_episodes, delete_video, parse_form, register_video

router = APIRouter(prefix="/videos", tags=["videos"])

UPLOAD_FORM = {  # the body `receive_upload` parses, described for /docs and clients
    "requestBody": {"required": True, "content": {"multipart/form-data": {"schema": {
        "type": "object", "required": ["file", "instrument", "task"],
        "properties": {
            "file": {"type": "string", "format": "binary", "description": "the video (any container PyAV decodes)"},
            "instrument": {"type": "string", "enum": ["lnd", "mcs"]},
            "task": {"type": "string", "minLength": 1, "pattern": r"\S",
                     "description": "what the surgeon does, e.g. 'pick up the needle'"},
            "camera": {"type": "string", "description": "camera.json (JSON text); left out: a 60 degree field of view"},
            "episodes": {"type": "string", "description": "JSON list of [start, end) frame ranges; default: all"},
            "target": {"type": "string", "description": "several instruments in view: the one to fit, 'X,Y' on "
                                                         "the first frame (pixels) or 'auto'; left out: one instrument"},
        }}}}},
}


@router.post("", status_code=201, response_model=VideoPublic, openapi_extra=UPLOAD_FORM,
             responses={413: {"description": "over the upload limit"}, 422: {"description": "not a usable video"}})
async def upload_video(request: Request, session: SessionDep, storage: StorageDep, settings: SettingsDep,
                       token: Uploader):
    """Streams the video to disk, validates it by decoding, stores it once by content, and queues its episodes."""
    declared = int(request.headers.get("content-length") or 0)
    if declared > settings.max_upload_bytes + (1 << 20):
        raise HTTPException(413, f"the upload is over the limit of {settings.max_upload_mb} MB")
    part = storage.upload_path()
    try:
        received = await receive_upload(request.headers.get("content-type", ""), request.stream(), part,
                                        settings.max_upload_bytes)
        form = parse_form(received.fields)
        # All database work in one worker thread and one transaction: on the event loop it
        # would block every request, and with SQLite wait on a lock its own thread holds.
        video, runs = await run_in_threadpool(_store, session, storage, received, form, token.name)
    except UploadError as e:
        raise HTTPException(e.status, str(e)) from None
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    finally:
        part.unlink(missing_ok=True)
    await run_in_threadpool(send_runs, request.app.state.celery, runs)
    return video


def _store(session, storage, received, form, actor: str):
    """The video, its episodes and their queued runs, committed together; the public video and the runs."""
    try:
        video = register_video(session, storage, received, form, actor)
        runs = mark_queued(session, video.episodes, actor)
        session.commit()
    except Exception:
        session.rollback()
        raise
    return video_public(video), runs


@router.get("", response_model=VideosPublic)
def list_videos(session: SessionDep, _: Reader, page: Page = 1, page_size: PageSize = 50):
    total = session.scalar(select(func.count()).select_from(Video))
    videos = session.scalars(select(Video).order_by(Video.id.desc()).offset((page - 1) * page_size).limit(page_size))
    return VideosPublic(items=[video_public(v) for v in videos], total=total, page=page, page_size=page_size)


@router.get("/{video_id}", response_model=VideoPublic)
def get_video(video_id: Id, session: SessionDep, _: Reader):
    return video_public(_video(session, video_id))


@router.delete("/{video_id}", status_code=204)
def remove_video(video_id: Id, session: SessionDep, storage: StorageDep, token: Uploader) -> None:
    delete_video(session, storage, _video(session, video_id), token.name)


@router.post("/{video_id}/episodes", status_code=201, response_model=list[EpisodePublic])
def create_episodes(video_id: Id, body: EpisodesCreate, request: Request, session: SessionDep, storage: StorageDep,
                    token: Uploader):
    video = _video(session, video_id)
    try:
        episodes = add_episodes(session, storage, video, body.episodes, token.name)
    except ValueError as e:
        session.rollback()
        raise HTTPException(422, str(e).replace(str(storage.video(video.path)), video.filename)) from None
    session.commit()
    queue_episodes(request.app.state.celery, session, episodes, token.name)
    return [episode_public(e) for e in episodes]


def _video(session, video_id: int) -> Video:
    video = session.get(Video, video_id)
    if video is None:
        raise HTTPException(404, f"no video {video_id}")
    return video
