"""Queueing episodes from the API: the database first, then the broker."""

from __future__ import annotations

import logging

from celery import Celery
from sqlalchemy.orm import Session

from api.lifecycle import start_run
from api.models import Episode
from workers.queue import send_stage

log = logging.getLogger(__name__)


def queue_episodes(celery: Celery, session: Session, episodes: list[Episode], actor: str) -> None:
    """Marks each episode queued and commits, then sends its first stage.

    A broker that is down does not fail the request: the episodes stay queued in the
    database and the workers' recovery sends them once it is back.
    """
    runs = [(episode.id, start_run(session, episode, actor)) for episode in episodes]
    session.commit()
    for episode_id, run_id in runs:
        try:
            send_stage(celery, "segment", episode_id, run_id)
        except Exception as e:  # kombu raises several kinds for an unreachable broker
            log.warning("episode %s queued in the database but not sent (%s); recovery will send it", episode_id, e)
