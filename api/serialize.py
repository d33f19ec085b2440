"""Rows to the public schemas."""

from __future__ import annotations

from api.models import Episode, Export, Video
from api.schemas import EpisodePublic, ExportPublic, Progress, VideoPublic


def episode_public(episode: Episode) -> EpisodePublic:
    video = episode.video
    return EpisodePublic(id=episode.id, video_id=episode.video_id, filename=video.filename,
                         instrument=video.instrument, task=video.task, start=episode.start, end=episode.end,
                         status=episode.status, error=episode.error, quality=episode.quality, target=episode.target,
                         progress=Progress(stage=episode.progress_stage, done=episode.progress_done,
                                           total=episode.progress_total),
                         created_at=episode.created_at, updated_at=episode.updated_at)


def video_public(video: Video) -> VideoPublic:
    fields = {name: getattr(video, name) for name in VideoPublic.model_fields if name != "episodes"}
    return VideoPublic(**fields, episodes=[episode_public(e) for e in video.episodes])


def export_public(export: Export) -> ExportPublic:
    return ExportPublic(id=export.id, name=export.name, format=export.format, camera_motion=export.camera_motion,
                        status=export.status, episode_ids=export.episode_ids, error=export.error, manifest=export.manifest,
                        archive_bytes=export.archive_bytes, created_by=export.created_by,
                        created_at=export.created_at,
                        progress=Progress(stage="export" if export.status == "building" else None,
                                          done=export.progress_done, total=export.progress_total))
