"""The instrument to fit when several are in view: checking a target, and changing an episode's."""

from __future__ import annotations

import dataclasses

from sqlalchemy.orm import Session

from api.models import AuditEvent, Episode
from api.queueing import Runs, mark_queued
from api.storage import Storage
from surgvil_label.pipeline import load_episode, write_episode
from surgvil_label.video import Camera

MAX_PX = 100_000  # before the frame size is known: bigger than any video, and "X,Y" fits the column


def normalise_target(text: str | None, size: tuple[int, int] | None = None) -> str | None:
    """A target as a form or a request gives it: "X,Y" (pixels of the first frame, x right, y down), "auto",
    or None for none (empty text too).

    With `size` (width, height) a point must be a pixel of the frame. Raises ValueError
    starting with "target:" saying what to give instead.
    """
    from surgvil_label.segment.instances import parse_target

    if text is None or not text.strip():
        return None
    try:
        point = parse_target(text)
    except ValueError as e:
        raise ValueError(f"target: {e}") from None
    if point == "auto":
        return point
    width, height = size or (MAX_PX, MAX_PX)
    if not (0 <= point[0] < width and 0 <= point[1] < height):
        where = (f"the {width}x{height} first frame; give X in 0..{width - 1} and Y in 0..{height - 1}" if size
                 else "the first frame; give X,Y in its pixels")
        raise ValueError(f"target: {text.strip()!r} is not a pixel of {where}, or 'auto'")
    return f"{point[0]},{point[1]}"


def retarget(session: Session, storage: Storage, episode: Episode, text: str | None, actor: str) -> Runs:
    """Makes `text` the episode's target (None clears it) and queues it again, committed; the run to send.

    The row, an audit event and the folder's episode.json change together: a ValueError
    (not a pixel of the first frame) or a Conflict (still running) changes nothing, and
    episode.json is put back when the commit fails.
    """
    video = episode.video
    target = normalise_target(text, (video.width, video.height))
    folder = storage.episode_dir(episode.id)
    before, camera = load_episode(folder), Camera.load(folder / "camera.json")
    written = False
    try:
        session.add(AuditEvent(actor=actor, action="target", video_id=episode.video_id, episode_id=episode.id,
                               detail={"from": episode.target, "to": target}))
        episode.target = target
        runs = mark_queued(session, [episode], actor)  # Conflict while it runs, before any file changes
        write_episode(folder, dataclasses.replace(before, target=target), camera)
        written = True
        session.commit()
    except Exception:
        session.rollback()
        if written:
            write_episode(folder, before, camera)
        raise
    return runs
