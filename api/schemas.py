"""What the API returns and accepts (OpenAPI at /docs)."""

from __future__ import annotations

import datetime as dt
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator


class Progress(BaseModel):
    stage: str | None
    done: int
    total: int


class EpisodePublic(BaseModel):
    id: int
    video_id: int
    filename: str
    instrument: str
    task: str
    start: int
    end: int
    status: str
    progress: Progress
    error: str | None
    quality: dict | None
    target: str | None = Field(description='the instrument fitted: "X,Y" on the first frame (pixels) or "auto"; '
                                           "null: one instrument in view")
    created_at: dt.datetime
    updated_at: dt.datetime


class EpisodesPublic(BaseModel):
    items: list[EpisodePublic]
    total: int
    page: int
    page_size: int


class VideoPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    sha256: str
    filename: str
    size_bytes: int
    frames: int
    fps: float
    width: int
    height: int
    codec: str
    instrument: str
    task: str
    camera: dict
    camera_estimated: bool
    target: str | None
    uploaded_by: str
    created_at: dt.datetime
    episodes: list[EpisodePublic]


class VideosPublic(BaseModel):
    items: list[VideoPublic]
    total: int
    page: int
    page_size: int


DbInt = Annotated[int, Field(ge=0, le=2**31 - 1)]


class EpisodesCreate(BaseModel):
    episodes: list[tuple[DbInt, DbInt]] = Field(min_length=1, max_length=10000, description="[start, end) frame ranges")


class RerunCreate(BaseModel):
    target: str | None = Field(None, max_length=64, description='the instrument to fit from now on: "X,Y" on the '
                               'first frame (pixels, x right, y down) or "auto"; null: none (one instrument); '
                               "left out: unchanged")


class ReviewCreate(BaseModel):
    decision: Literal["accept", "reject"]
    reason: str | None = Field(None, max_length=2000, description="required to reject")


class EventPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    at: dt.datetime
    actor: str
    action: str
    detail: dict


class ExportFilter(BaseModel):
    status: Literal["accepted", "labeled"] = "accepted"
    task: str | None = None
    instrument: str | None = None


class ExportCreate(BaseModel):
    format: Literal["lerobot", "gr00t"]
    episode_ids: list[DbInt] | None = Field(None, min_length=1, max_length=100000)
    filter: ExportFilter = Field(default_factory=ExportFilter)
    name: str | None = Field(None, max_length=128)
    camera_motion: Literal["split", "drop", "keep"] = Field(
        "split", description="episodes whose endoscope moved or that hold a cut: split = each still stretch becomes "
                             "its own dataset episode; drop = left out; keep = exported whole")


class ExportPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    format: str
    camera_motion: str
    status: str
    episode_ids: list[int]
    progress: Progress
    error: str | None
    manifest: dict | None
    archive_bytes: int | None
    created_by: str
    created_at: dt.datetime


class ExportsPublic(BaseModel):
    items: list[ExportPublic]
    total: int
    page: int
    page_size: int


class TokenCreate(BaseModel):
    role: Literal["admin", "uploader", "reviewer", "consumer"]
    name: str = Field(min_length=1, max_length=128)

    @field_validator("name")
    @classmethod
    def _says_who(cls, name: str) -> str:
        if not name.strip():  # Python's whitespace, U+0085 and the like included
            raise ValueError("a token needs a name saying who or what uses it")
        return name


class TokenCreated(BaseModel):
    id: int
    name: str
    role: str
    token: str = Field(description="shown this once; only its hash is stored")


class Health(BaseModel):
    status: Literal["ok", "degraded"]
    database: str
    broker: str
    storage: str


class ErrorPublic(BaseModel):
    """Every error: the reason (text), or for malformed fields FastAPI's list of field errors."""

    detail: str | list[dict]


ERRORS = {status: {"model": ErrorPublic, "description": description} for status, description in {
    401: "no token, or an unknown or revoked one",
    403: "the token's role may not do this",
    404: "no such video, episode, export or file",
    409: "the state does not allow it now (e.g. still running, not labeled yet)",
    413: "the upload is over the limit",
    415: "the body is not multipart/form-data",
    422: "the input is invalid; the reason says what to change",
    503: "the database or another dependency is unreachable",
}.items()}
