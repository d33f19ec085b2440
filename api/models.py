"""Database rows: videos, their episodes, the jobs that label them, API tokens and the audit trail."""

from __future__ import annotations

import datetime as dt
from enum import StrEnum

from sqlalchemy import JSON, BigInteger, DateTime, Float, ForeignKey, Integer, String, Text, TypeDecorator, UniqueConstraint
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator):
    """Timestamps in UTC, read back as aware datetimes (SQLite keeps no time zone)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_result_value(self, value, dialect):
        return value.replace(tzinfo=dt.UTC) if value is not None and value.tzinfo is None else value


class Base(DeclarativeBase):
    type_annotation_map = {dt.datetime: UTCDateTime, dict: JSON, list: JSON}


class Status(StrEnum):
    """Episode states (DESIGN.md "Service"); `failed` keeps the error, re-running is explicit."""

    uploaded = "uploaded"
    queued = "queued"
    segmenting = "segmenting"
    fitting = "fitting"
    labeled = "labeled"
    accepted = "accepted"
    rejected = "rejected"
    failed = "failed"


RUNNING = (Status.queued, Status.segmenting, Status.fitting)
REVIEWABLE = (Status.labeled, Status.accepted, Status.rejected)


class Role(StrEnum):
    admin = "admin"
    uploader = "uploader"
    reviewer = "reviewer"
    consumer = "consumer"


class Video(Base):
    __tablename__ = "videos"

    id: Mapped[int] = mapped_column(primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), index=True)
    filename: Mapped[str] = mapped_column(String(255))  # as uploaded, for display only; never a path
    path: Mapped[str] = mapped_column(String(255))  # the stored blob, relative to the data folder
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    frames: Mapped[int]
    fps: Mapped[float] = mapped_column(Float)
    width: Mapped[int]
    height: Mapped[int]
    codec: Mapped[str] = mapped_column(String(32))
    instrument: Mapped[str] = mapped_column(String(32))
    task: Mapped[str] = mapped_column(Text)
    camera: Mapped[dict]
    camera_estimated: Mapped[bool]
    target: Mapped[str | None] = mapped_column(String(32))  # "X,Y" or "auto" with several instruments in view
    uploaded_by: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    episodes: Mapped[list[Episode]] = relationship(back_populates="video", cascade="all, delete-orphan",
                                                   order_by="Episode.start")


class Episode(Base):
    __tablename__ = "episodes"

    id: Mapped[int] = mapped_column(primary_key=True)
    video_id: Mapped[int] = mapped_column(ForeignKey("videos.id", ondelete="CASCADE"), index=True)
    start: Mapped[int]
    end: Mapped[int]
    status: Mapped[str] = mapped_column(String(16), default=Status.uploaded, index=True)
    run_id: Mapped[str | None] = mapped_column(String(32))  # the current labelling run; older messages are ignored
    progress_stage: Mapped[str | None] = mapped_column(String(16))
    progress_done: Mapped[int] = mapped_column(default=0)
    progress_total: Mapped[int] = mapped_column(default=0)
    error: Mapped[str | None] = mapped_column(Text)
    quality: Mapped[dict | None]
    target: Mapped[str | None] = mapped_column(String(32))  # the video's at first; changed by a rerun with a target
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)

    video: Mapped[Video] = relationship(back_populates="episodes")
    jobs: Mapped[list[Job]] = relationship(back_populates="episode", cascade="all, delete-orphan", order_by="Job.id")


class Job(Base):
    """One stage of one run of an episode: who runs it, its heartbeat, how it ended."""

    __tablename__ = "jobs"
    __table_args__ = (UniqueConstraint("episode_id", "run_id", "stage"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    episode_id: Mapped[int] = mapped_column(ForeignKey("episodes.id", ondelete="CASCADE"), index=True)
    run_id: Mapped[str] = mapped_column(String(32))
    stage: Mapped[str] = mapped_column(String(16))
    status: Mapped[str] = mapped_column(String(16), default="running")  # running | done | failed
    worker: Mapped[str | None] = mapped_column(String(255))
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    heartbeat_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    finished_at: Mapped[dt.datetime | None]
    error: Mapped[str | None] = mapped_column(Text)

    episode: Mapped[Episode] = relationship(back_populates="jobs")


class Export(Base):
    """A dataset built from episodes; immutable once built."""

    __tablename__ = "exports"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    format: Mapped[str] = mapped_column(String(16))
    # split | drop | keep: what the export does with episodes whose endoscope moved or that hold a cut
    camera_motion: Mapped[str] = mapped_column(String(8), default="split", server_default="split")
    status: Mapped[str] = mapped_column(String(16), default="queued")  # queued | building | built | failed
    episode_ids: Mapped[list]
    progress_done: Mapped[int] = mapped_column(default=0)
    progress_total: Mapped[int] = mapped_column(default=0)
    error: Mapped[str | None] = mapped_column(Text)
    manifest: Mapped[dict | None]
    archive_bytes: Mapped[int | None] = mapped_column(BigInteger)
    created_by: Mapped[str] = mapped_column(String(128))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow, onupdate=utcnow)


class Token(Base):
    __tablename__ = "tokens"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(128))
    role: Mapped[str] = mapped_column(String(16))
    secret_hash: Mapped[str] = mapped_column(String(64), unique=True)  # sha256 of the token; the token is never stored
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    revoked_at: Mapped[dt.datetime | None]


class AuditEvent(Base):
    """Who did what when. Kept when its video or episode is deleted, so ids are not foreign keys."""

    __tablename__ = "audit_events"

    id: Mapped[int] = mapped_column(primary_key=True)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow, index=True)
    actor: Mapped[str] = mapped_column(String(128))
    action: Mapped[str] = mapped_column(String(32))  # upload, status, review, rerun, target, delete, token
    video_id: Mapped[int | None] = mapped_column(index=True)
    episode_id: Mapped[int | None] = mapped_column(index=True)
    detail: Mapped[dict] = mapped_column(default=dict)
