"""Queueing episodes from the API: the database first, then the broker."""

from __future__ import annotations

import logging

from celery import Celery
from sqlalchemy.orm import Session

from api.lifecycle import start_run
from api.models import Episode
from workers.queue import send_stage

log = logging.getLogger(__name__)


Runs = list[tuple[int, str]]  # (episode id, run id)


def queue_episodes(celery: Celery, session: Session, episodes: list[Episode], actor: str) -> None:
    """Marks each episode queued and commits, then sends its first stage."""
    runs = mark_queued(session, episodes, actor)
    session.commit()
    send_runs(celery, runs)


def mark_queued(session: Session, episodes: list[Episode], actor: str) -> Runs:
    """Each episode queued under a fresh run, in the caller's transaction (nothing is sent yet)."""
    return [(episode.id, start_run(session, episode, actor)) for episode in episodes]


def send_runs(celery: Celery, runs: Runs) -> None:
    """Sends each run's first stage. A broker that is down does not fail the request: the
    episodes stay queued in the database and the workers' recovery sends them once it is back.
    """
    for episode_id, run_id in runs:
        try:
            send_stage(celery, "segment", episode_id, run_id)
        except Exception as e:  # kombu raises several kinds for an unreachable broker
            log.warning("episode %s queued in the database but not sent (%s); recovery will send it", episode_id, e)
