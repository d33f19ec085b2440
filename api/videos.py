"""Turning a received upload into a stored video with its episodes, and removing one."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import av
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from api.models import AuditEvent, Episode, Video
from api.storage import Storage
from api.targets import normalise_target
from api.uploads import ReceivedUpload
from surgvil_label.instruments import available_instruments
from surgvil_label.pipeline import plan_episode, write_episode
from surgvil_label.video import Camera, probe_video


@dataclass(frozen=True)
class UploadForm:
    instrument: str
    task: str
    camera: Camera | None
    ranges: list[tuple[int, int]] | None
    target: str | None = None


def parse_form(fields: dict[str, str]) -> UploadForm:
    """The form fields beside the file, or a ValueError naming the field that is wrong."""
    instrument = fields.get("instrument", "").strip()
    if instrument not in available_instruments():
        raise ValueError(f"instrument: {instrument!r} is not one of {', '.join(available_instruments())}")
    task = fields.get("task", "").strip()
    if not task:
        raise ValueError("task: describe what the surgeon does, e.g. 'pick up the needle'")
    camera = None
    if fields.get("camera", "").strip():
        try:
            camera = Camera.from_dict(json.loads(fields["camera"]))
        except (ValueError, TypeError, AttributeError) as e:
            raise ValueError(f"camera: not the camera.json of DESIGN.md ({e}); "
                             'give {"width","height","fx","fy","cx","cy","dist"} or leave it out') from None
    ranges = parse_ranges(fields["episodes"]) if fields.get("episodes", "").strip() else None
    return UploadForm(instrument, task, camera, ranges, normalise_target(fields.get("target")))


def parse_ranges(text: str) -> list[tuple[int, int]]:
    try:
        ranges = [(int(a), int(b)) for a, b in json.loads(text)]
    except (ValueError, TypeError) as e:
        raise ValueError(f"episodes: expected a JSON list of [start, end) frame ranges, e.g. [[0, 90]] ({e})") from None
    if not ranges:
        raise ValueError("episodes: the list is empty; leave it out to label the whole video")
    return ranges


def register_video(session: Session, storage: Storage, received: ReceivedUpload, form: UploadForm,
                   actor: str) -> Video:
    """Validates the received file by decoding it, stores it once by content, and adds the video and its episodes.

    Raises ValueError (nothing stored) when the file is not a decodable video or a range
    or the camera does not fit it.
    """
    name = _display_name(received.filename)
    try:
        info = probe_video(received.path)
        ranges = form.ranges or [(0, info.frames)]
        camera = form.camera or Camera.from_fov(info.width, info.height)
        normalise_target(form.target, (info.width, info.height))  # a pixel of this video's frames
        for start, end in ranges:  # the same checks the pipeline makes, before anything is stored
            plan_episode(received.path, form.instrument, form.task, camera, start, end, form.target)
    except ValueError as e:  # say the client's file name, not where the server keeps it
        raise ValueError(str(e).replace(str(received.path), name).replace(received.path.name, name)) from None
    with av.open(str(received.path)) as container:
        container_name = container.format.name
    relative = storage.keep_video(received.path, received.sha256, container_name)
    video = Video(sha256=received.sha256, filename=name, path=str(relative),
                  size_bytes=received.size, frames=info.frames, fps=info.fps, width=info.width, height=info.height,
                  codec=info.codec, instrument=form.instrument, task=form.task, camera=camera.to_dict(),
                  camera_estimated=form.camera is None, target=form.target, uploaded_by=actor)
    session.add(video)
    session.flush()
    session.add(AuditEvent(actor=actor, action="upload", video_id=video.id,
                           detail={"sha256": video.sha256, "filename": video.filename, "size_bytes": video.size_bytes}))
    add_episodes(session, storage, video, ranges, actor)
    return video


def add_episodes(session: Session, storage: Storage, video: Video, ranges: list[tuple[int, int]],
                 actor: str) -> list[Episode]:
    """New episodes of a stored video, each with its folder (episode.json, camera.json)."""
    camera = Camera.from_dict(video.camera)
    planned = [plan_episode(storage.video(video.path), video.instrument, video.task, camera, s, e, video.target)[0]
               for s, e in ranges]
    episodes = [Episode(video=video, start=p.start, end=p.end, target=video.target) for p in planned]
    session.add_all(episodes)
    session.flush()
    for episode, plan in zip(episodes, planned):
        plan = dataclasses.replace(plan, camera_estimated=video.camera_estimated)
        write_episode(storage.episode_dir(episode.id), plan, camera)
        session.add(AuditEvent(actor=actor, action="status", video_id=video.id, episode_id=episode.id,
                               detail={"from": None, "to": episode.status, "range": [plan.start, plan.end]}))
    return episodes


def delete_video(session: Session, storage: Storage, video: Video, actor: str) -> None:
    """Removes the video and its episodes, then their folders, and the file once no other upload shares it.

    The files go only after the database has committed, so a failed commit loses nothing.
    """
    episodes = [e.id for e in video.episodes]
    shared = session.scalar(select(func.count()).where(Video.path == video.path, Video.id != video.id))
    session.add(AuditEvent(actor=actor, action="delete", video_id=video.id,
                           detail={"episodes": episodes, "sha256": video.sha256}))
    session.delete(video)
    session.commit()
    for episode_id in episodes:
        storage.drop_episode(episode_id)
    if not shared:
        storage.drop_video(video.path)


def _display_name(filename: str) -> str:
    """The client's file name, for display only: its last path part, printable, at most 255 characters."""
    name = Path(filename.replace("\\", "/")).name
    return "".join(c for c in name if c.isprintable())[:255] or "video"
