"""Rows to the public schemas."""

from __future__ import annotations

from api.models import Episode, Video
from api.schemas import EpisodePublic, Progress, VideoPublic


def episode_public(episode: Episode) -> EpisodePublic:
    return EpisodePublic(id=episode.id, video_id=episode.video_id, start=episode.start, end=episode.end,
                         status=episode.status, error=episode.error, quality=episode.quality,
                         progress=Progress(stage=episode.progress_stage, done=episode.progress_done,
                                           total=episode.progress_total),
                         created_at=episode.created_at, updated_at=episode.updated_at)


def video_public(video: Video) -> VideoPublic:
    fields = {name: getattr(video, name) for name in VideoPublic.model_fields if name != "episodes"}
    return VideoPublic(**fields, episodes=[episode_public(e) for e in video.episodes])
