"""The one settings object of the service: every `SURGVIL_*` variable, for the API, the workers and the CLI."""

from __future__ import annotations

import functools
from pathlib import Path

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Defaults are the embedded service: SQLite and a filesystem broker inside `data_dir`, loopback only."""

    model_config = SettingsConfigDict(env_prefix="SURGVIL_")

    data_dir: Path = Path("data")
    database_url: str = Field("", description="SQLAlchemy URL; default: SQLite in data_dir")
    broker_url: str = Field("", description="Celery broker; default: the filesystem broker in data_dir")
    host: str = "127.0.0.1"
    port: int = 8000
    viewer_host: str = Field("127.0.0.1", description="where the viser 3D review view listens")
    viewer_port: int = Field(8080, description="the 3D view's port; 0 turns it off")
    max_upload_mb: int = Field(4096, gt=0)
    device: str = Field("auto", description="torch device of the workers: auto, cpu, cuda, cuda:1 ...")
    stage_time_limit_s: int = Field(4 * 3600, gt=0, description="a stage running longer is stopped and failed")
    stale_job_s: int = Field(120, gt=0, description="a running stage silent this long is taken as lost")
    visibility_timeout_s: int = Field(0, ge=0, description="Redis: redeliver unacknowledged tasks after this; "
                                                           "default: the stage time limit plus 10 minutes")
    demo: bool = Field(True, description="on the first start of `serve`, upload a synthetic demo episode")

    @field_validator("data_dir")
    @classmethod
    def _absolute(cls, value: Path) -> Path:
        return value.expanduser().resolve()

    @property
    def database(self) -> str:
        return self.database_url or f"sqlite:///{self.data_dir / 'surgvil.db'}"

    @property
    def broker(self) -> str:
        return self.broker_url or "filesystem://"

    @property
    def embedded_broker(self) -> bool:
        return self.broker.startswith("filesystem://")

    @property
    def broker_folder(self) -> Path:
        return self.data_dir / "broker"

    @property
    def max_upload_bytes(self) -> int:
        return self.max_upload_mb * 1024 * 1024

    def check_exposure(self) -> None:
        """Raises UnsafeSettings when listening beyond loopback with a default secret, or the 3D view exposed."""
        _check_exposure(self)


LOOPBACK = {"127.0.0.1", "localhost", "::1"}
DEFAULT_PASSWORDS = {"", "postgres", "password", "surgvil", "secret", "changeme", "change-me", "admin"}


class UnsafeSettings(ValueError):
    """Settings that would expose the service with a default secret or without a login."""


def _check_exposure(settings: Settings) -> None:
    problems = []
    if settings.host not in LOOPBACK and not settings.database.startswith("sqlite"):
        from sqlalchemy.engine import make_url

        if (make_url(settings.database).password or "") in DEFAULT_PASSWORDS:
            problems.append(f"SURGVIL_HOST={settings.host} is reachable from other machines but the database "
                            "password is empty or a default one; set a strong one in SURGVIL_DATABASE_URL")
    if settings.viewer_port and settings.viewer_host not in LOOPBACK:
        problems.append(f"SURGVIL_VIEWER_HOST={settings.viewer_host}: the 3D view has no login of its own; keep "
                        "it on 127.0.0.1 (reach it through an SSH tunnel) or turn it off with SURGVIL_VIEWER_PORT=0")
    if problems:
        raise UnsafeSettings("; ".join(problems))


@functools.lru_cache
def get_settings() -> Settings:
    return Settings()
