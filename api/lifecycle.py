"""Episode state changes, each one an audit event; shared by the routes and the workers."""

from __future__ import annotations

import uuid

from sqlalchemy.orm import Session

from api.models import REVIEWABLE, RUNNING, AuditEvent, Episode, Status


def set_status(session: Session, episode: Episode, status: Status, actor: str, **detail) -> None:
    if episode.status != status:
        session.add(AuditEvent(actor=actor, action="status", video_id=episode.video_id, episode_id=episode.id,
                               detail={"from": episode.status, "to": str(status), **detail}))
    episode.status = status


def start_run(session: Session, episode: Episode, actor: str) -> str:
    """Marks the episode queued under a fresh run id; messages of older runs are then ignored.

    The caller commits, then sends the first task: should sending fail, the worker's
    recovery finds the queued episode and sends it again.
    """
    if episode.status in RUNNING:
        raise Conflict(f"episode {episode.id} is already {episode.status}; wait for it to finish")
    episode.run_id = uuid.uuid4().hex
    episode.error = None
    episode.progress_stage, episode.progress_done, episode.progress_total = None, 0, 0
    set_status(session, episode, Status.queued, actor, run=episode.run_id)
    return episode.run_id


def review(session: Session, episode: Episode, decision: str, reason: str | None, actor: str) -> AuditEvent:
    """Accepts or rejects a labelled episode; a later decision supersedes an earlier one, both stay recorded."""
    if episode.status not in REVIEWABLE:
        raise Conflict(f"episode {episode.id} is {episode.status}; only labelled episodes can be reviewed")
    reason = (reason or "").strip()
    if decision == "reject" and not reason:
        raise ValueError("a rejection needs a reason, e.g. 'jaw angle wrong from frame 40'")
    event = AuditEvent(actor=actor, action="review", video_id=episode.video_id, episode_id=episode.id,
                       detail={"decision": decision, "reason": reason or None, "previous": episode.status})
    session.add(event)
    set_status(session, episode, Status.accepted if decision == "accept" else Status.rejected, actor)
    return event


class Conflict(Exception):
    """The request is valid but the episode's state does not allow it now (HTTP 409)."""
