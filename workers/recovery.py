"""Finding episodes whose stage message was lost, and sending it again.

Messages are lost when a broker restarts without persistence, when the embedded broker's
worker is killed (the filesystem transport deletes a message as it is delivered), or when
the API could not reach the broker after committing an upload. The database says what
should be running; a stage whose heartbeat stopped, or an episode waiting with nothing in
the queues, is sent again. A duplicate is harmless: stages are claimed in the database.
"""

from __future__ import annotations

import logging
import threading

from celery import Celery
from kombu.exceptions import ChannelError
from sqlalchemy import select

from api.config import Settings
from api.db import session_scope
from api.models import RUNNING, Episode, Export, Job, utcnow
from workers.celery_app import QUEUES
from workers.queue import STAGES, send_export, send_stage

log = logging.getLogger(__name__)


def lost_stages(settings: Settings, queues_empty: bool) -> list[tuple[str, int, str]]:
    """(stage, episode id, run id) of each running episode whose current stage nobody holds."""
    lost = []
    with session_scope(settings.database) as session:
        for episode in session.scalars(select(Episode).where(Episode.status.in_(RUNNING))):
            jobs = {j.stage: j for j in session.scalars(select(Job).where(Job.episode_id == episode.id,
                                                                           Job.run_id == episode.run_id))}
            stage = next((s for s in STAGES if s not in jobs or jobs[s].status != "done"), None)
            if stage is None:
                continue
            job = jobs.get(stage)
            since = job.heartbeat_at if job is not None else episode.updated_at
            idle = (utcnow() - since).total_seconds()
            waiting = job is None or job.status != "running"
            if idle > settings.stale_job_s and (not waiting or queues_empty):
                lost.append((stage, episode.id, episode.run_id))
    return lost


def lost_exports(settings: Settings, queues_empty: bool) -> list[int]:
    """Ids of exports queued with nothing in the queues, or building with no progress for `stale_job_s`."""
    with session_scope(settings.database) as session:
        exports = session.scalars(select(Export).where(Export.status.in_(("queued", "building"))))
        return [e.id for e in exports if (utcnow() - e.updated_at).total_seconds() > settings.stale_job_s
                and (e.status == "building" or queues_empty)]


def recover(celery: Celery, settings: Settings) -> int:
    """Sends every lost stage and export again; returns how many."""
    queues_empty = _queues_empty(celery)
    lost = lost_stages(settings, queues_empty)
    for stage, episode_id, run_id in lost:
        log.warning("episode %s: stage %s of run %s was lost; sending it again", episode_id, stage, run_id)
        send_stage(celery, stage, episode_id, run_id)
    exports = lost_exports(settings, queues_empty)
    for export_id in exports:
        log.warning("export %s was lost; sending it again", export_id)
        send_export(celery, export_id)
    return len(lost) + len(exports)


def start_recovery_thread(celery: Celery, settings: Settings) -> threading.Thread:
    """Runs `recover` now and then every half `stale_job_s`, for as long as the worker lives."""

    def loop():
        while True:
            try:
                recover(celery, settings)
            except Exception:  # the database or broker may be down for a while; try again later
                log.exception("recovery pass failed")
            threading.Event().wait(settings.stale_job_s / 2)

    thread = threading.Thread(target=loop, name="surgvil-recovery", daemon=True)
    thread.start()
    return thread


def _queues_empty(celery: Celery) -> bool:
    with celery.connection_for_write() as connection:
        channel = connection.default_channel
        return all(_waiting(channel, queue) == 0 for queue in QUEUES)


def _waiting(channel, queue: str) -> int:
    try:
        return channel.queue_declare(queue, passive=True).message_count
    except ChannelError:  # Redis drops an empty queue's key: a queue not found holds nothing
        return 0
