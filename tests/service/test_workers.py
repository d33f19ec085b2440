"""Real worker processes label uploads end to end: on SQLite with the embedded broker, and on
PostgreSQL with Redis. A killed worker's episode finishes once a worker is back; a failed stage
fails its episode with an actionable error and nothing else."""

from __future__ import annotations

import json

import pytest
from sqlalchemy import select

from api.db import session_scope
from api.models import AuditEvent, Job
from tests.service.conftest import make_settings, upload, wait_for

pytestmark = pytest.mark.services

LABELED = 300  # seconds an episode of 12 small frames may take on 2 busy cores


@pytest.fixture(params=["embedded", "postgresql+redis"])
def backend(request, tmp_path):
    if request.param == "embedded":
        return make_settings(tmp_path / "data")
    return make_settings(tmp_path / "data", database_url=request.getfixturevalue("postgres_url"),
                         broker_url=request.getfixturevalue("redis_url"), visibility_timeout_s=8)


@pytest.fixture
def clip(synth_episode):
    return synth_episode(frames=12, needle=True, seed=3)


def _upload_clip(client, headers, clip, **fields):
    response = upload(client, headers, clip / "video.mp4", camera=(clip / "camera.json").read_text(), **fields)
    assert response.status_code == 201, response.text
    return response.json()["episodes"][0]["id"]


def _episode(client, headers, episode_id):
    return client.get(f"/api/v1/episodes/{episode_id}", headers=headers).json()


def _statuses(settings, episode_id) -> list[str]:
    with session_scope(settings.database) as session:
        events = session.scalars(select(AuditEvent).where(AuditEvent.episode_id == episode_id,
                                                          AuditEvent.action == "status").order_by(AuditEvent.id))
        return [e.detail["to"] for e in events]


def _settled(client, headers, episode_id):
    episode = _episode(client, headers, episode_id)
    return episode if episode["status"] in ("labeled", "failed") else None


def test_an_upload_goes_through_every_state_to_labeled(backend, client_for, worker_for, clip):
    from api.auth import create_token

    client = client_for(backend)
    with session_scope(backend.database) as session:
        headers = {"Authorization": f"Bearer {create_token(session, 'admin', 'lab admin')}"}
    worker_for(backend)
    episode_id = _upload_clip(client, headers, clip)
    progress = wait_for(lambda: _episode(client, headers, episode_id)["progress"]["total"] or None, LABELED,
                        "progress to be reported")
    assert progress > 0
    episode = wait_for(lambda: _settled(client, headers, episode_id), LABELED, "the episode to be labeled")
    assert episode["status"] == "labeled", episode["error"]
    assert _statuses(backend, episode_id) == ["uploaded", "queued", "segmenting", "fitting", "labeled"]
    poses = client.get(f"/api/v1/episodes/{episode_id}/poses", headers=headers).json()
    assert [f["index"] for f in poses["frames"]] == list(range(12)) and poses["instrument"] == "lnd"
    assert episode["quality"]["frames"] == 12 and 0 <= episode["quality"]["mean_confidence"] <= 1
    mask = client.get(f"/api/v1/episodes/{episode_id}/masks/0.png", headers=headers)
    assert mask.status_code == 200 and mask.content[:4] == b"\x89PNG"
    folder = backend.data_dir / "episodes" / str(episode_id)
    assert {"masks", "needle.json", "poses.json", "actions.parquet", "overlay.mp4"} <= {p.name for p in folder.iterdir()}
    with session_scope(backend.database) as session:
        jobs = session.scalars(select(Job).where(Job.episode_id == episode_id).order_by(Job.id)).all()
        assert [(j.stage, j.status, j.attempts) for j in jobs] == [("segment", "done", 1), ("fit", "done", 1),
                                                                     ("finish", "done", 1)]


def test_a_worker_killed_mid_fit_is_replaced_and_the_episode_finishes(backend, client_for, worker_for, clip):
    from api.auth import create_token

    client = client_for(backend)
    with session_scope(backend.database) as session:
        headers = {"Authorization": f"Bearer {create_token(session, 'admin', 'lab admin')}"}
    first = worker_for(backend)
    episode_id = _upload_clip(client, headers, clip)
    wait_for(lambda: _episode(client, headers, episode_id)["status"] == "fitting", LABELED, "fitting to start")
    first.kill()
    worker_for(backend)
    episode = wait_for(lambda: _settled(client, headers, episode_id), LABELED, "the episode to finish")
    assert episode["status"] == "labeled", episode["error"]
    with session_scope(backend.database) as session:
        fit = session.scalar(select(Job).where(Job.episode_id == episode_id, Job.stage == "fit"))
        assert fit.status == "done" and fit.attempts == 2
    poses = json.loads((backend.data_dir / "episodes" / str(episode_id) / "poses.json").read_text())
    assert len(poses["frames"]) == 12


def test_a_failed_stage_fails_its_episode_and_the_next_one_still_labels(settings, client_for, worker_for, clip,
                                                                        small_video):
    from api.auth import create_token

    client = client_for(settings)
    with session_scope(settings.database) as session:
        headers = {"Authorization": f"Bearer {create_token(session, 'admin', 'lab admin')}"}
    worker_for(settings)
    noise = upload(client, headers, small_video).json()["episodes"][0]["id"]
    good = _upload_clip(client, headers, clip)
    failed = wait_for(lambda: _settled(client, headers, noise), LABELED, "the noise episode to settle")
    assert failed["status"] == "failed" and failed["error"].startswith("fit: no frame shows the tool")
    assert wait_for(lambda: _settled(client, headers, good), LABELED, "the good episode")["status"] == "labeled"
    rerun = client.post(f"/api/v1/episodes/{noise}/rerun", headers=headers)
    assert rerun.status_code == 200 and rerun.json()["status"] == "queued" and rerun.json()["error"] is None


def test_a_stage_past_its_time_limit_is_stopped_and_fails_its_episode(tmp_path, client_for, worker_for, clip):
    from api.auth import create_token

    settings = make_settings(tmp_path / "data", stage_time_limit_s=4)
    client = client_for(settings)
    with session_scope(settings.database) as session:
        headers = {"Authorization": f"Bearer {create_token(session, 'admin', 'lab admin')}"}
    worker_for(settings)
    episode_id = _upload_clip(client, headers, clip)
    episode = wait_for(lambda: _settled(client, headers, episode_id), LABELED, "the episode to stop")
    assert episode["status"] == "failed"
    assert "time limit of 4 s" in episode["error"] and "SURGVIL_STAGE_TIME_LIMIT_S" in episode["error"]
