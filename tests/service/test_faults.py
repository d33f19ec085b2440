"""Faults the service must survive, tried for real: Redis restarted under running episodes, the API
killed mid-upload, the database refusing connections, and a full disk under a stage.

Each fault is made with the real thing (a Redis server stopped and started, SIGKILL, PostgreSQL
refusing a database, a tmpfs filled up) against real worker processes, and each test checks what
is left afterwards: episodes labeled, folders clean, answers 503 then 200, artifacts unchanged.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import pytest
from sqlalchemy import create_engine, event, select, text

from api.db import engine_for, session_scope
from api.models import Job
from tests.service.conftest import POSTGRES, Worker, make_settings, upload, wait_for

LABELED = 400  # seconds an episode of 3 small frames may take on 2 cores that other jobs keep busy


# --- helpers -----------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _admin(settings) -> dict:
    from api.auth import create_token

    with session_scope(settings.database) as session:
        return {"Authorization": f"Bearer {create_token(session, 'admin', 'lab admin')}"}


def _upload_clip(client, headers, clip, **fields) -> list[int]:
    response = upload(client, headers, clip / "video.mp4", camera=(clip / "camera.json").read_text(), **fields)
    assert response.status_code == 201, response.text
    return [e["id"] for e in response.json()["episodes"]]


def _episode(client, headers, episode_id) -> dict:
    return client.get(f"/api/v1/episodes/{episode_id}", headers=headers).json()


def _settled(client, headers, episode_id) -> dict | None:
    episode = _episode(client, headers, episode_id)
    return episode if episode["status"] in ("labeled", "failed") else None


def _jobs(settings, episode_id) -> list[tuple[str, str]]:
    with session_scope(settings.database) as session:
        jobs = session.scalars(select(Job).where(Job.episode_id == episode_id).order_by(Job.id))
        return [(j.stage, j.status) for j in jobs]


def _contents(folder: Path) -> dict[str, str]:
    """Every file under `folder` (hidden ones too) -> the SHA-256 of its bytes."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _files(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if p.is_file()] if folder.exists() else []


@pytest.fixture
def clip(synth_episode):
    return synth_episode(frames=12, needle=True, seed=3)


# --- Redis restarted while episodes are queued and running -------------------------------------------


class RedisServer:
    """A Redis of this test's own, configured as the machine's (nothing kept on disk).

    A private server on a free port, so that restarting it cannot break other tests that use
    the machine's Redis at the same time.
    """

    def __init__(self, folder: Path):
        self.port, self.folder, self.process = _free_port(), folder, None
        self.url = f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> None:
        self.process = subprocess.Popen(
            ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "no",
             "--dir", str(self.folder)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_for(self.ping, 10, f"redis-server on port {self.port} to start", interval=0.1)

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()  # SIGTERM with --save "": a clean exit that keeps nothing
            self.process.wait(timeout=10)

    def ping(self) -> bool:
        import redis

        try:
            return redis.Redis(port=self.port, socket_timeout=1).ping()
        except redis.ConnectionError:
            return False

    def keys(self) -> int:
        import redis

        return redis.Redis(port=self.port).dbsize()


@pytest.fixture
def redis_server(tmp_path):
    server = RedisServer(tmp_path)
    server.start()
    yield server
    server.stop()  # whatever the test did, no server is left behind


@pytest.mark.services
def test_episodes_queued_and_running_when_redis_restarts_are_all_labeled(redis_server, postgres_url, tmp_path,
                                                                          client_for, worker_for, clip):
    settings = make_settings(tmp_path / "data", database_url=postgres_url, broker_url=redis_server.url,
                             visibility_timeout_s=8)
    client = client_for(settings)
    headers = _admin(settings)
    worker = worker_for(settings)
    first, second = _upload_clip(client, headers, clip, episodes="[[0, 3], [3, 6]]")  # short: fits are slow
    wait_for(lambda: "fitting" in {_episode(client, headers, e)["status"] for e in (first, second)}, LABELED,
             "an episode to be fitting")
    assert redis_server.keys() > 0  # a stage is queued or unacknowledged: the restart loses it
    redis_server.stop()
    time.sleep(3)  # down long enough for the worker to notice and retry
    redis_server.start()
    assert redis_server.keys() == 0  # nothing kept on disk: every message is gone
    for episode_id in (first, second):
        episode = wait_for(lambda: _settled(client, headers, episode_id), LABELED, f"episode {episode_id} to settle")
        assert episode["status"] == "labeled", episode["error"]
        assert {stage for stage, status in _jobs(settings, episode_id) if status == "done"} == {"segment", "fit",
                                                                                                 "finish"}
        poses = json.loads((settings.data_dir / "episodes" / str(episode_id) / "poses.json").read_text())
        assert len(poses["frames"]) == 3
    assert worker.process.poll() is None, "the worker exited instead of reconnecting"


# --- the API killed during an upload -----------------------------------------------------------------


class Api:
    """`surgvil-label serve --no-worker` on a free port, as a user starts it."""

    def __init__(self, data_dir: Path):
        self.port = _free_port()
        self.base = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "SURGVIL_DATA_DIR": str(data_dir), "SURGVIL_PORT": str(self.port),
                    "SURGVIL_DEMO": "false", "SURGVIL_VIEWER_PORT": "0", "OMP_NUM_THREADS": "1"}
        self.process = None

    def start(self) -> str:
        """Starts it and waits until it answers; returns the first line it printed."""
        self.process = subprocess.Popen([sys.executable, "-m", "surgvil_label", "serve", "--no-worker"], env=self.env,
                                        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        line = self.process.stdout.readline()
        wait_for(lambda: _status(f"{self.base}/healthz") == 200, 60, "the API to answer")
        return line

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()

    def stop(self) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.terminate()
            self.process.wait(timeout=30)


def _status(url: str) -> int | None:
    try:
        return httpx.get(url, timeout=2).status_code
    except httpx.HTTPError:
        return None


@pytest.fixture
def api(tmp_path):
    server = Api(tmp_path / "data")
    yield server
    server.stop()


def _slow_multipart(boundary: str, chunks: int, chunk: bytes, pause_s: float):
    """A multipart upload body that trickles its file part, as a large upload over a slow link does."""
    for name, value in (("instrument", "lnd"), ("task", "pick up the needle")):
        yield f'--{boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n'.encode()
    yield (f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="long.mp4"\r\n'
           "Content-Type: video/mp4\r\n\r\n").encode()
    for _ in range(chunks):
        yield chunk
        time.sleep(pause_s)
    yield f"\r\n--{boundary}--\r\n".encode()


@pytest.mark.services
def test_an_upload_cut_off_by_an_api_restart_leaves_nothing_behind(api, tmp_path):
    data = tmp_path / "data"
    token = re.search(r"svl_[A-Za-z0-9_-]+", api.start()).group(0)
    headers = {"Authorization": f"Bearer {token}", "Content-Type": "multipart/form-data; boundary=fault"}
    # 200 MiB at ~25 MiB/s: still streaming for seconds after the API has received the first megabytes
    body = _slow_multipart("fault", chunks=800, chunk=os.urandom(256 * 1024), pause_s=0.01)
    outcome = {}

    def send():
        try:
            outcome["status"] = httpx.post(f"{api.base}/api/v1/videos", headers=headers, content=body,
                                           timeout=120).status_code
        except httpx.HTTPError as e:
            outcome["error"] = e

    sender = threading.Thread(target=send, daemon=True)
    sender.start()
    parts = wait_for(lambda: [p for p in (data / "uploads").glob("*.part") if p.stat().st_size > (4 << 20)], 60,
                     "the upload to be part way on disk")
    api.kill()
    sender.join(timeout=60)
    assert "error" in outcome, f"the upload finished ({outcome}) before the API was killed"
    assert [p.exists() for p in parts] == [True]  # SIGKILL runs no cleanup: the partial file is there
    api.start()  # the restarted API clears what the killed one left
    assert list((data / "uploads").iterdir()) == []
    assert _files(data / "videos") == [] and _files(data / "episodes") == []
    videos = httpx.get(f"{api.base}/api/v1/videos", headers={"Authorization": f"Bearer {token}"}).json()
    assert videos["total"] == 0


# --- the database unreachable ------------------------------------------------------------------------


class Database:
    """Makes one PostgreSQL database unreachable while the server goes on serving the others."""

    def __init__(self, url: str):
        self.name = url.rsplit("/", 1)[1]
        self.admin = create_engine(f"{POSTGRES}/test", isolation_level="AUTOCOMMIT")

    def refuse(self) -> None:
        """New connections are refused and the open ones are cut, as when its server goes away."""
        with self.admin.connect() as connection:
            connection.execute(text(f'ALTER DATABASE "{self.name}" ALLOW_CONNECTIONS false'))
            connection.execute(text("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE datname = :name"),
                               {"name": self.name})

    def allow(self) -> None:
        with self.admin.connect() as connection:
            connection.execute(text(f'ALTER DATABASE "{self.name}" ALLOW_CONNECTIONS true'))


@pytest.fixture
def database(postgres_url):
    database = Database(postgres_url)
    yield database
    database.allow()  # so the fixture that made it can drop it
    database.admin.dispose()


@pytest.fixture
def pg_settings(tmp_path, postgres_url):
    return make_settings(tmp_path / "data", database_url=postgres_url)


def _assert_unreachable(response, what: str) -> None:
    assert response.status_code == 503, f"{what}: {response.status_code} {response.text}"
    assert "database is unreachable" in response.json()["detail"], what


def test_an_unreachable_database_answers_503_with_a_reason_and_recovers_by_itself(pg_settings, database,
                                                                                  client_for, small_video):
    client = client_for(pg_settings)
    headers = _admin(pg_settings)
    assert client.get("/api/v1/episodes", headers=headers).status_code == 200
    database.refuse()
    _assert_unreachable(client.get("/api/v1/episodes", headers=headers), "a list")
    _assert_unreachable(client.get("/api/v1/videos/1", headers=headers), "a video")
    _assert_unreachable(upload(client, headers, small_video), "an upload")
    health = client.get("/healthz")
    assert health.status_code == 503 and health.json()["database"].startswith("unreachable: OperationalError")
    assert health.json()["broker"] == "ok" and health.json()["storage"] == "ok"
    assert list((pg_settings.data_dir / "uploads").glob("*.part")) == []
    database.allow()
    assert client.get("/healthz").status_code == 200  # the same app, with no restart
    assert client.get("/api/v1/episodes", headers=headers).status_code == 200
    assert upload(client, headers, small_video).status_code == 201


def test_a_database_lost_in_the_middle_of_a_request_answers_503(pg_settings, database, client_for):
    client = client_for(pg_settings)
    headers = _admin(pg_settings)
    engine = engine_for(pg_settings.database)

    # The token lookup has succeeded by the time the route queries the episodes: the fault hits the route.
    def cut_off(conn, cursor, statement, *_):
        if "FROM episodes" in statement:
            database.refuse()

    event.listen(engine, "before_cursor_execute", cut_off)
    try:
        _assert_unreachable(client.get("/api/v1/episodes", headers=headers), "a list")
    finally:
        event.remove(engine, "before_cursor_execute", cut_off)
    database.allow()
    assert client.get("/api/v1/episodes", headers=headers).status_code == 200


# --- a full disk under a stage -----------------------------------------------------------------------


class QueueWorker(Worker):
    """A worker that takes only some queues: `gpu` runs segment and fit, `cpu` runs finish."""

    def __init__(self, settings, log: Path, queues: str):
        super().__init__(settings, log)
        self.queues = queues

    def start(self) -> QueueWorker:
        out = open(self.log, "ab")
        self.process = subprocess.Popen([sys.executable, "-m", "surgvil_label", "worker", "--queues", self.queues],
                                        env=self.env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        return self


@pytest.fixture
def queue_worker_for(tmp_path):
    workers = []

    def make(settings, queues: str) -> QueueWorker:
        worker = QueueWorker(settings, tmp_path / f"worker-{queues}.log", queues).start()
        workers.append(worker)
        return worker

    yield make
    for worker in workers:
        worker.stop()


@pytest.fixture
def small_disk(tmp_path):
    """data/episodes/ on a 16 MiB tmpfs of its own; the rest of data/ (database, broker) on the real disk."""
    folder = tmp_path / "data" / "episodes"
    folder.mkdir(parents=True)
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(folder)], capture_output=True,
                             text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root or CAP_SYS_ADMIN): {mounted.stderr.strip()}")
    yield folder
    subprocess.run(["umount", "--lazy", str(folder)], check=True)


def _fill(folder: Path) -> None:
    """Writes a file into `folder` until its filesystem has no byte left."""
    filler = folder / ".filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)
    try:
        while True:
            os.write(fd, b"\0" * (1 << 20))  # a short write first, then ENOSPC
    except OSError as e:
        assert e.errno == errno.ENOSPC, e
    finally:
        os.close(fd)
    assert os.statvfs(folder).f_bavail == 0


@pytest.mark.services
def test_a_full_disk_fails_the_stage_clearly_and_keeps_the_earlier_artifacts(small_disk, tmp_path, client_for,
                                                                             queue_worker_for, clip):
    settings = make_settings(tmp_path / "data")
    client = client_for(settings)
    headers = _admin(settings)
    queue_worker_for(settings, "gpu")  # segment and fit; finish waits for a cpu worker
    (episode_id,) = _upload_clip(client, headers, clip, episodes="[[0, 3]]")
    wait_for(lambda: ("fit", "done") in _jobs(settings, episode_id), LABELED, "the fit to be done")
    folder = small_disk / str(episode_id)
    before = _contents(folder)
    assert "poses.json" in before and "masks/000002.png" in before
    _fill(small_disk)
    queue_worker_for(settings, "cpu")  # finish writes actions.parquet and overlay.mp4 to a disk with no space left
    episode = wait_for(lambda: _settled(client, headers, episode_id), LABELED, "the finish stage to fail")
    assert episode["status"] == "failed"
    assert episode["error"] == f"finish: the disk is full at {folder}; free space and re-run the episode"
    assert _contents(folder) == before  # masks and poses untouched, no half-written or temporary file left
    assert dict(_jobs(settings, episode_id)) == {"segment": "done", "fit": "done", "finish": "failed"}
