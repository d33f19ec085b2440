"""Service fixtures: settings on SQLite + the embedded broker or PostgreSQL + Redis, an API client,
tokens per role, real worker processes, and small real videos."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432"
REDIS = "redis://127.0.0.1:6379"


@pytest.fixture
def postgres_url():
    """A fresh PostgreSQL database for one test, dropped after it."""
    from sqlalchemy import create_engine, text

    admin = create_engine(f"{POSTGRES}/test", isolation_level="AUTOCOMMIT")
    name = f"t_{uuid.uuid4().hex[:12]}"
    try:
        with admin.connect() as connection:
            connection.execute(text(f'CREATE DATABASE "{name}"'))
    except Exception as e:  # the machine's PostgreSQL is part of the test environment
        pytest.fail(f"PostgreSQL at {POSTGRES} is not reachable: {e}")
    yield f"{POSTGRES}/{name}"
    from api.db import engine_for

    engine_for(f"{POSTGRES}/{name}").dispose()
    with admin.connect() as connection:
        connection.execute(text(f'DROP DATABASE "{name}" WITH (FORCE)'))
    admin.dispose()


@pytest.fixture
def redis_url():
    """A Redis database emptied before and after the test."""
    import redis

    url = f"{REDIS}/7"
    client = redis.Redis.from_url(url)
    client.flushdb()
    yield url
    client.flushdb()


def make_settings(data_dir: Path, **overrides):
    from api.config import Settings

    return Settings(data_dir=data_dir, demo=False, device="cpu", stale_job_s=6, **overrides)


@pytest.fixture
def settings(tmp_path):
    """The embedded default: SQLite and the filesystem broker in a temporary data folder."""
    return make_settings(tmp_path / "data")


@pytest.fixture(params=["sqlite", "postgresql"])
def any_settings(request, tmp_path):
    """The same test on the embedded SQLite and on the machine's PostgreSQL."""
    if request.param == "sqlite":
        return make_settings(tmp_path / "data")
    return make_settings(tmp_path / "data", database_url=request.getfixturevalue("postgres_url"))


@pytest.fixture
def client_for():
    from fastapi.testclient import TestClient

    from api.main import create_app

    clients = []

    def make(settings):
        client = TestClient(create_app(settings))
        client.__enter__()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(client_for, any_settings):
    return client_for(any_settings)


@pytest.fixture
def token_for(client):
    """Factory: an Authorization header for a new token of this role."""
    from api.auth import create_token
    from api.db import session_scope

    def make(role: str) -> dict:
        with session_scope(client.app.state.settings.database) as session:
            return {"Authorization": f"Bearer {create_token(session, role, f'test {role}')}"}

    return make


@pytest.fixture
def admin(token_for):
    return token_for("admin")


@pytest.fixture(scope="session")
def small_video(tmp_path_factory) -> Path:
    """A real 64x48 H.264 clip of 12 noise frames: decodable, cheap, not an instrument."""
    from surgvil_label.video import open_video_writer

    path = tmp_path_factory.mktemp("videos") / "noise.mp4"
    rng = np.random.default_rng(0)
    with open_video_writer(path, 64, 48, 30.0) as writer:
        for _ in range(12):
            writer.write(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    return path


def upload(client, headers, video: Path, **fields):
    form = {"instrument": "lnd", "task": "pick up the needle", **fields}
    with open(video, "rb") as f:
        return client.post("/api/v1/videos", headers=headers, data=form, files={"file": (video.name, f, "video/mp4")})


class Worker:
    """A real `surgvil-label worker` process with the test's settings."""

    def __init__(self, settings, log: Path):
        self.env = {**os.environ, "OMP_NUM_THREADS": "1", **_environment(settings)}
        self.log = log
        self.process = None

    def start(self) -> Worker:
        out = open(self.log, "ab")
        self.process = subprocess.Popen([sys.executable, "-m", "surgvil_label", "worker"], env=self.env,
                                        stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        return self

    def kill(self) -> None:
        """SIGKILL to the worker and its pool, as an out-of-memory kill or a pulled plug would."""
        os.killpg(self.process.pid, signal.SIGKILL)
        self.process.wait()

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            os.kill(self.process.pid, signal.SIGQUIT)  # Celery's cold shutdown: the test is over
            try:
                self.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.kill()


def _environment(settings) -> dict:
    return {"SURGVIL_DATA_DIR": str(settings.data_dir), "SURGVIL_DATABASE_URL": settings.database_url,
            "SURGVIL_BROKER_URL": settings.broker_url, "SURGVIL_DEVICE": settings.device,
            "SURGVIL_STALE_JOB_S": str(settings.stale_job_s), "SURGVIL_DEMO": "false",
            "SURGVIL_VISIBILITY_TIMEOUT_S": str(settings.visibility_timeout_s),
            "SURGVIL_STAGE_TIME_LIMIT_S": str(settings.stage_time_limit_s)}


@pytest.fixture
def worker_for(tmp_path):
    workers = []

    def make(settings) -> Worker:
        worker = Worker(settings, tmp_path / f"worker-{len(workers)}.log").start()
        workers.append(worker)
        return worker

    yield make
    for worker in workers:
        worker.stop()


def wait_for(predicate, timeout: float, what: str, interval: float = 0.5):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
