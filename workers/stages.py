"""Running one stage of one episode for a worker: claim it, run the pipeline, record how it went.

Each stage is safe to run twice. A message from an older run (the episode was re-run) or
for a stage another live worker holds is dropped; a stage already done is not redone and
only sends the next one. The pipeline writes every artifact atomically, so a worker
killed mid-stage leaves the previous artifacts intact for the stage to be redone.
"""

from __future__ import annotations

import errno
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

from sqlalchemy import select

from api.config import Settings
from api.db import session_scope
from api.lifecycle import set_status
from api.models import RUNNING, Episode, Job, Status, utcnow
from api.storage import Storage
from surgvil_label import pipeline

STATUS = {"segment": Status.segmenting, "fit": Status.fitting, "finish": Status.fitting}


def _worker_name() -> str:
    """Which process runs a stage: the pool's children share the parent's host, not its pid."""
    return f"worker@{socket.gethostname()}:{os.getpid()}"


def run_stage(settings: Settings, stage: str, episode_id: int, run_id: str) -> bool:
    """Runs `stage` unless it is stale, done or held elsewhere; True when the next stage should be sent."""
    claim = _claim(settings, stage, episode_id, run_id)
    if claim != "claimed":
        return claim == "done"
    folder = Storage(settings.data_dir).episode_dir(episode_id)
    reporter = _Reporter(settings, episode_id, run_id, stage)
    try:
        with reporter:
            result = STAGE_WORK[stage](folder, reporter, _device(settings))
    except Exception as e:  # any failure ends the episode's run with a message a user can act on
        _finish(settings, stage, episode_id, run_id, error=_message(stage, e, settings.stage_time_limit_s, folder))
        return False
    _finish(settings, stage, episode_id, run_id, quality=result if stage == "finish" else None)
    return True


def _claim(settings: Settings, stage: str, episode_id: int, run_id: str) -> str:
    with session_scope(settings.database) as session:
        episode = session.get(Episode, episode_id, with_for_update=True)
        if episode is None or episode.run_id != run_id or episode.status not in RUNNING:
            return "stale"
        job = session.scalar(select(Job).where(Job.episode_id == episode_id, Job.run_id == run_id,
                                                Job.stage == stage))
        if job is not None and job.status == "done":
            return "done"
        if job is not None and job.status == "running" and not _stale(job, settings):
            return "held"
        if job is None:
            job = Job(episode_id=episode_id, run_id=run_id, stage=stage)
            session.add(job)
        job.status, job.worker, job.attempts, job.error = "running", _worker_name(), (job.attempts or 0) + 1, None
        job.started_at = job.heartbeat_at = utcnow()
        set_status(session, episode, STATUS[stage], _worker_name(), stage=stage, attempt=job.attempts)
        episode.progress_stage, episode.progress_done, episode.progress_total = stage, 0, 0
        return "claimed"


def _stale(job: Job, settings: Settings) -> bool:
    return (utcnow() - job.heartbeat_at).total_seconds() > settings.stale_job_s


def _finish(settings: Settings, stage: str, episode_id: int, run_id: str, error: str | None = None,
            quality: dict | None = None) -> None:
    with session_scope(settings.database) as session:
        episode = session.get(Episode, episode_id, with_for_update=True)
        job = session.scalar(select(Job).where(Job.episode_id == episode_id, Job.run_id == run_id,
                                                Job.stage == stage))
        if episode is None or job is None or episode.run_id != run_id:
            return  # deleted or re-run meanwhile: nothing of this run is kept
        job.status, job.finished_at, job.error = ("failed" if error else "done"), utcnow(), error
        if error:
            episode.error = error
            set_status(session, episode, Status.failed, _worker_name(), stage=stage, error=error)
        elif stage == "finish":
            episode.quality = quality
            episode.progress_stage = None
            set_status(session, episode, Status.labeled, _worker_name())


class _Reporter:
    """The pipeline's progress callback: writes progress and a heartbeat to the database, at most once a second.

    A thread keeps the heartbeat going through long silent steps (the first frame's fit),
    so the recovery never mistakes a busy stage for a lost one.
    """

    def __init__(self, settings: Settings, episode_id: int, run_id: str, stage: str):
        self.settings, self.episode_id, self.run_id, self.stage = settings, episode_id, run_id, stage
        self.last = 0.0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._beat, daemon=True)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if time.monotonic() - self.last < 1.0 and done < total:
            return
        self.last = time.monotonic()
        self._write(stage, done, total)

    def _beat(self) -> None:
        while not self.stop.wait(max(1.0, self.settings.stale_job_s / 5)):
            self._write()

    def _write(self, stage: str | None = None, done: int = 0, total: int = 0) -> None:
        with session_scope(self.settings.database) as session:
            job = session.scalar(select(Job).where(Job.episode_id == self.episode_id, Job.run_id == self.run_id,
                                                    Job.stage == self.stage))
            if job is not None:
                job.heartbeat_at = utcnow()
            episode = session.get(Episode, self.episode_id)
            if stage is not None and episode is not None and episode.run_id == self.run_id:
                episode.progress_stage, episode.progress_done, episode.progress_total = stage, done, total


def _segment(folder, progress, device) -> None:
    pipeline.run_segment(folder, progress, device)
    pipeline.run_camera_motion(folder, progress)
    pipeline.run_instances(folder, progress)
    pipeline.run_needle(folder, progress)


def _fit(folder, progress, device) -> None:
    pipeline.run_fit(folder, progress, device)


def _finish_stage(folder, progress, device) -> dict:
    pipeline.run_actions(folder, progress)
    pipeline.run_overlay(folder, progress, device)
    return pipeline.quality_summary(folder)


STAGE_WORK: dict[str, Callable] = {"segment": _segment, "fit": _fit, "finish": _finish_stage}


def _device(settings: Settings) -> str:
    if settings.device != "auto":
        return settings.device
    import torch

    return "cuda" if torch.cuda.is_available() else "cpu"


def _message(stage: str, error: Exception, limit_s: int, folder: Path | None = None) -> str:
    """What the episode's error says; `folder` is its episode folder, where its stages write."""
    if type(error).__name__ == "SoftTimeLimitExceeded":
        return (f"{stage}: stopped at the time limit of {limit_s} s; "
                "label a shorter range or raise SURGVIL_STAGE_TIME_LIMIT_S")
    if isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT):
        # "[Errno 28] No space left on device" says neither where nor what to do; pyarrow's names no file
        where = Path(error.filename).parent if error.filename else folder or "the data folder"
        return f"{stage}: the disk is full at {where}; free space and re-run the episode"
    if isinstance(error, (ValueError, FileExistsError, FileNotFoundError)):
        return f"{stage}: {error}"
    return f"{stage}: {type(error).__name__}: {error}; re-run the episode, and report it if it fails again"
