"""/api/v1/episodes: list, show, artifacts, re-run, review."""

from __future__ import annotations

from typing import Annotated, Literal
from urllib.parse import urlsplit

import cv2
from fastapi import APIRouter, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import FileResponse
from sqlalchemy import case, func, select

from api.deps import MAX_ID, FrameIndex, Id, Page, PageSize, Reader, Relabeler, Reviewer, SessionDep, StorageDep
from api.lifecycle import Conflict, review
from api.models import REVIEWABLE, AuditEvent, Episode, Status, Video
from api.queueing import queue_episodes, send_runs
from api.schemas import EpisodePublic, EpisodesPublic, EventPublic, RerunCreate, ReviewCreate
from api.serialize import episode_public
from api.targets import retarget
from surgvil_label.video import read_frame

router = APIRouter(prefix="/episodes", tags=["episodes"])


@router.get("", response_model=EpisodesPublic)
def list_episodes(session: SessionDep, _: Reader, status: Status | None = None,
                  video_id: Annotated[int | None, Query(ge=1, le=MAX_ID)] = None,
                  instrument: str | None = None, task: str | None = None,
                  order: Literal["id", "review"] = Query("id", description="review: labelled, undecided first"),
                  page: Page = 1, page_size: PageSize = 50):
    query = select(Episode).join(Video)
    if status is not None:
        query = query.where(Episode.status == status)
    if video_id is not None:
        query = query.where(Episode.video_id == video_id)
    if instrument:
        query = query.where(Video.instrument == instrument)
    if task:
        query = query.where(Video.task.contains(task))
    total = session.scalar(select(func.count()).select_from(query.subquery()))
    ordering = (case((Episode.status == Status.labeled, 0), else_=1), Episode.id) if order == "review" else (Episode.id,)
    rows = session.scalars(query.order_by(*ordering).offset((page - 1) * page_size).limit(page_size))
    return EpisodesPublic(items=[episode_public(e) for e in rows], total=total, page=page, page_size=page_size)


@router.get("/{episode_id}", response_model=EpisodePublic)
def get_episode(episode_id: Id, session: SessionDep, _: Reader):
    return episode_public(_episode(session, episode_id))


@router.get("/{episode_id}/poses")
def get_poses(episode_id: Id, session: SessionDep, storage: StorageDep, _: Reader) -> Response:
    """The episode's poses.json (DESIGN.md, "Stage contracts")."""
    return _episode_json(session, storage, episode_id, "poses.json")


@router.get("/{episode_id}/masks/{index}.png", response_class=FileResponse)
def get_mask(episode_id: Id, index: FrameIndex, session: SessionDep, storage: StorageDep, _: Reader):
    episode = _episode(session, episode_id)
    _check_index(episode, index)
    path = storage.episode_dir(episode.id) / "masks" / f"{index:06d}.png"
    if not path.exists():
        raise HTTPException(404, f"episode {episode_id} has no masks yet")
    return FileResponse(path, media_type="image/png")


@router.get("/{episode_id}/frames/{index}.jpg", response_class=Response)
async def get_frame(episode_id: Id, index: FrameIndex, session: SessionDep, storage: StorageDep, _: Reader):
    """Frame `index` of the episode (0 is its first frame) as JPEG."""
    episode = _episode(session, episode_id)
    _check_index(episode, index)
    rgb = await run_in_threadpool(read_frame, storage.video(episode.video.path), episode.start + index)
    return _jpeg(rgb, cache=True)  # a stored video never changes


@router.get("/{episode_id}/overlay/{index}.jpg", response_class=Response)
async def get_overlay_frame(episode_id: Id, index: FrameIndex, session: SessionDep, storage: StorageDep, _: Reader):
    """Frame `index` of overlay.mp4: the fitted model's outline over the frame (orange where flagged)."""
    episode = _episode(session, episode_id)
    _check_index(episode, index)
    overlay = storage.episode_dir(episode.id) / "overlay.mp4"
    if not overlay.exists():
        raise HTTPException(404, f"episode {episode_id} has no overlay yet; wait until it is labeled")
    return _jpeg(await run_in_threadpool(read_frame, overlay, index), cache=False)  # a re-run redraws it


@router.get("/{episode_id}/needle")
def get_needle(episode_id: Id, session: SessionDep, storage: StorageDep, _: Reader) -> Response:
    """needle.json: the first frame's needle centre (px) and tangent, or null with the reason."""
    return _episode_json(session, storage, episode_id, "needle.json")


@router.post("/{episode_id}/rerun", response_model=EpisodePublic,
             responses={409: {"description": "still running"}, 422: {"description": "not a pixel of the first frame"}})
def rerun_episode(episode_id: Id, request: Request, session: SessionDep, storage: StorageDep, token: Relabeler,
                  body: RerunCreate | None = None):
    """Labels the episode again; a body's `target` first becomes the instrument to fit (episode.json too)."""
    episode = _episode(session, episode_id)
    try:
        if body is not None and "target" in body.model_fields_set:
            send_runs(request.app.state.celery, retarget(session, storage, episode, body.target, token.name))
        else:
            queue_episodes(request.app.state.celery, session, [episode], token.name)
    except Conflict as e:
        raise HTTPException(409, str(e)) from None
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    return episode_public(episode)


@router.post("/{episode_id}/review", response_model=EventPublic, status_code=201,
             responses={409: {"description": "not labeled yet"}})
def review_episode(episode_id: Id, body: ReviewCreate, session: SessionDep, token: Reviewer):
    episode = _episode(session, episode_id)
    try:
        event = review(session, episode, body.decision, body.reason, token.name)
    except Conflict as e:
        raise HTTPException(409, str(e)) from None
    except ValueError as e:
        raise HTTPException(422, str(e)) from None
    session.commit()
    return event


@router.post("/{episode_id}/view3d", responses={503: {"description": "the 3D view is not running"}})
def view_in_3d(episode_id: Id, request: Request, session: SessionDep, token: Reviewer) -> dict:
    """Shows the episode in the viser 3D view; returns its address. Its Accept/Reject record as this reviewer."""
    episode = _episode(session, episode_id)
    viewer = request.app.state.viewer
    if viewer is None:
        raise HTTPException(503, "the 3D view is not running; start the service with SURGVIL_VIEWER_PORT set")
    if episode.status not in REVIEWABLE:
        raise HTTPException(409, f"episode {episode_id} is {episode.status}; the 3D view shows labelled episodes")
    try:
        viewer.show(episode.id, token.name)
    except FileNotFoundError as e:
        raise HTTPException(409, str(e)) from None
    # The browser reaches the view by the name it reached the API by, not by the bind address.
    return {"url": f"http://{request.url.hostname}:{urlsplit(viewer.url).port}/", "episode_id": episode.id}


@router.get("/{episode_id}/events", response_model=list[EventPublic])
def list_events(episode_id: Id, session: SessionDep, _: Reader):
    """The episode's audit trail, oldest first: state changes and review decisions with who and when."""
    _episode(session, episode_id)
    return session.scalars(select(AuditEvent).where(AuditEvent.episode_id == episode_id).order_by(AuditEvent.id))


def _episode(session, episode_id: int) -> Episode:
    episode = session.get(Episode, episode_id)
    if episode is None:
        raise HTTPException(404, f"no episode {episode_id}")
    return episode


def _episode_json(session, storage, episode_id: int, name: str) -> FileResponse:
    path = storage.episode_dir(_episode(session, episode_id).id) / name
    if not path.exists():
        raise HTTPException(404, f"episode {episode_id} has no {name} yet; wait until it is labeled")
    return FileResponse(path, media_type="application/json")


def _jpeg(rgb, cache: bool) -> Response:
    ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
    return Response(jpeg.tobytes(), media_type="image/jpeg",
                    headers={"Cache-Control": "private, max-age=86400" if cache else "no-cache"})


def _check_index(episode: Episode, index: int) -> None:
    if not 0 <= index < episode.end - episode.start:
        raise HTTPException(404, f"episode {episode.id} has frames 0..{episode.end - episode.start - 1}")
