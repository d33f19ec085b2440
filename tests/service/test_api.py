"""The API in process, on SQLite and on PostgreSQL: uploads, validation, auth, pagination, review rules."""

from __future__ import annotations

import json

import pytest
from sqlalchemy import func, select

from api.db import session_scope
from api.models import AuditEvent, Episode, Video
from tests.service.conftest import upload


def _stored_videos(client) -> list:
    return sorted(p.name for p in (client.app.state.settings.data_dir / "videos").rglob("*") if p.is_file())


def _count(client, model) -> int:
    with session_scope(client.app.state.settings.database) as session:
        return session.scalar(select(func.count()).select_from(model))


def test_an_upload_is_stored_once_by_content_and_its_episodes_are_queued(client, admin, small_video):
    first = upload(client, admin, small_video, episodes="[[0, 6], [6, 12]]")
    assert first.status_code == 201, first.text
    body = first.json()
    assert (body["frames"], body["width"], body["height"], body["codec"]) == (12, 64, 48, "h264")
    assert [(e["start"], e["end"], e["status"]) for e in body["episodes"]] == [(0, 6, "queued"), (6, 12, "queued")]
    assert body["camera_estimated"] is True and body["camera"]["width"] == 64
    second = upload(client, admin, small_video, task="tie a knot")
    assert second.status_code == 201 and second.json()["sha256"] == body["sha256"]
    assert second.json()["episodes"][0]["end"] == 12  # default: the whole video
    assert _stored_videos(client) == [f"{body['sha256']}.mp4"]
    folder = client.app.state.settings.data_dir / "episodes" / str(body["episodes"][1]["id"])
    assert json.loads((folder / "episode.json").read_text())["start"] == 6
    assert (folder / "camera.json").exists()


BAD_UPLOADS = [
    ({"instrument": "scalpel"}, "instrument"),
    ({"task": "  "}, "task"),
    ({"camera": "{not json"}, "camera"),
    ({"camera": json.dumps({"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 320, "cy": 240,
                            "dist": [0, 0, 0, 0, 0]})}, "640x480"),
    ({"episodes": "[[0, 40]]"}, "outside the video"),
    ({"episodes": "[[5, 5]]"}, "outside the video"),
    ({"episodes": "zero"}, "episodes"),
    ({"target": "64,10"}, "not a pixel of the 64x48 first frame"),
]


@pytest.mark.parametrize("fields, message", BAD_UPLOADS)
def test_a_bad_form_is_refused_with_the_reason_and_nothing_is_stored(client, admin, small_video, fields, message):
    response = upload(client, admin, small_video, **fields)
    assert response.status_code == 422 and message in response.json()["detail"]
    assert _count(client, Video) == 0 and _count(client, Episode) == 0 and _stored_videos(client) == []
    assert list((client.app.state.settings.data_dir / "uploads").iterdir()) == []


def test_files_that_are_not_videos_are_refused_by_decoding(client, admin, tmp_path, small_video):
    text = tmp_path / "notes.mp4"
    text.write_text("not a video at all")
    truncated = tmp_path / "cut.mp4"
    truncated.write_bytes(small_video.read_bytes()[:300])
    for path in (text, truncated):
        response = upload(client, admin, path)
        assert response.status_code == 422, response.text
        assert path.name in response.json()["detail"] and str(tmp_path) not in response.json()["detail"]
    assert _count(client, Video) == 0 and _stored_videos(client) == []


def test_a_request_without_the_file_or_not_multipart_is_refused(client, admin):
    assert client.post("/api/v1/videos", headers=admin, data={"instrument": "lnd", "task": "x"}).status_code in (
        415, 422)
    missing = client.post("/api/v1/videos", headers=admin, files={"instrument": (None, "lnd")})
    assert missing.status_code == 422 and "'file'" in missing.json()["detail"]
    assert client.post("/api/v1/videos", headers=admin, json={"file": "x"}).status_code == 415


def test_an_upload_past_the_limit_answers_413_and_leaves_nothing(client_for, tmp_path, small_video):
    from tests.service.conftest import make_settings

    settings = make_settings(tmp_path / "small", max_upload_mb=1)
    client = client_for(settings)
    from api.auth import create_token

    with session_scope(settings.database) as session:
        headers = {"Authorization": f"Bearer {create_token(session, 'uploader', 'u')}"}
    big = tmp_path / "big.mp4"
    big.write_bytes(small_video.read_bytes() + bytes(2 << 20))
    response = upload(client, headers, big)  # refused by its declared length, before reading
    assert response.status_code == 413 and "1 MB" in response.json()["detail"]
    boundary = "x7boundary"

    def chunked_body():  # no Content-Length: the limit is enforced while streaming
        yield (f'--{boundary}\r\nContent-Disposition: form-data; name="instrument"\r\n\r\nlnd\r\n'
               f'--{boundary}\r\nContent-Disposition: form-data; name="task"\r\n\r\ncut\r\n'
               f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.mp4"\r\n'
               "Content-Type: video/mp4\r\n\r\n").encode()
        for _ in range(40):
            yield bytes(64 * 1024)
        yield f"\r\n--{boundary}--\r\n".encode()

    streamed = client.post("/api/v1/videos", headers={**headers, "content-type": f"multipart/form-data; boundary={boundary}"},
                           content=chunked_body())
    assert streamed.status_code == 413, streamed.text
    assert list((settings.data_dir / "uploads").iterdir()) == []


def test_tokens_and_roles_guard_every_action(client, token_for, small_video):
    assert client.get("/api/v1/videos").status_code == 401
    assert client.get("/api/v1/videos", headers={"Authorization": "Bearer svl_wrong"}).status_code == 401
    consumer, reviewer, uploader = token_for("consumer"), token_for("reviewer"), token_for("uploader")
    assert client.get("/api/v1/episodes", headers=consumer).status_code == 200
    assert upload(client, reviewer, small_video).status_code == 403
    assert upload(client, consumer, small_video).status_code == 403
    created = upload(client, uploader, small_video)
    assert created.status_code == 201
    episode = created.json()["episodes"][0]["id"]
    review = {"decision": "accept"}
    assert client.post(f"/api/v1/episodes/{episode}/review", headers=uploader, json=review).status_code == 403
    assert client.post("/api/v1/tokens", headers=uploader, json={"role": "admin", "name": "x"}).status_code == 403
    assert client.delete(f"/api/v1/videos/{created.json()['id']}", headers=reviewer).status_code == 403


def test_a_revoked_token_is_refused(client, admin):
    made = client.post("/api/v1/tokens", headers=admin, json={"role": "reviewer", "name": "annotator 1"})
    assert made.status_code == 201
    headers = {"Authorization": f"Bearer {made.json()['token']}"}
    assert client.get("/api/v1/episodes", headers=headers).status_code == 200
    assert client.delete(f"/api/v1/tokens/{made.json()['id']}", headers=admin).status_code == 204
    assert client.get("/api/v1/episodes", headers=headers).status_code == 401


def test_a_token_named_only_by_whitespace_is_refused(client, admin):
    for name in ("   ", "\x85", "\u2003"):  # U+0085 and the em space are whitespace too
        made = client.post("/api/v1/tokens", headers=admin, json={"role": "reviewer", "name": name})
        assert made.status_code == 422, made.text
        assert "name saying who" in made.text


def test_episodes_page_and_filter(client, admin, small_video):
    video = upload(client, admin, small_video, episodes=json.dumps([[i, i + 2] for i in range(0, 10, 2)])).json()
    page = client.get("/api/v1/episodes", headers=admin, params={"page": 2, "page_size": 2}).json()
    assert page["total"] == 5 and [e["start"] for e in page["items"]] == [4, 6]
    assert client.get("/api/v1/episodes", headers=admin, params={"status": "labeled"}).json()["total"] == 0
    assert client.get("/api/v1/episodes", headers=admin, params={"video_id": video["id"] + 1}).json()["total"] == 0
    assert client.get("/api/v1/episodes", headers=admin, params={"status": "nonsense"}).status_code == 422
    added = client.post(f"/api/v1/videos/{video['id']}/episodes", headers=admin, json={"episodes": [[10, 12]]})
    assert added.status_code == 201 and added.json()[0]["status"] == "queued"
    outside = client.post(f"/api/v1/videos/{video['id']}/episodes", headers=admin, json={"episodes": [[10, 99]]})
    assert outside.status_code == 422 and "outside" in outside.json()["detail"]


def test_review_needs_a_labeled_episode_and_a_reason_to_reject(client, admin, small_video):
    episode_id = upload(client, admin, small_video).json()["episodes"][0]["id"]
    url = f"/api/v1/episodes/{episode_id}/review"
    assert client.post(url, headers=admin, json={"decision": "accept"}).status_code == 409
    with session_scope(client.app.state.settings.database) as session:
        session.get(Episode, episode_id).status = "labeled"
    assert client.post(url, headers=admin, json={"decision": "reject"}).status_code == 422
    assert client.post(url, headers=admin, json={"decision": "reject", "reason": "jaw wrong"}).status_code == 201
    assert client.post(url, headers=admin, json={"decision": "accept"}).status_code == 201
    assert client.get(f"/api/v1/episodes/{episode_id}", headers=admin).json()["status"] == "accepted"
    events = client.get(f"/api/v1/episodes/{episode_id}/events", headers=admin).json()
    reviews = [e["detail"] for e in events if e["action"] == "review"]
    assert [(r["decision"], r["reason"]) for r in reviews] == [("reject", "jaw wrong"), ("accept", None)]
    assert all(e["actor"] == "test admin" for e in events if e["action"] == "review")


def test_rerun_of_a_running_episode_is_refused_and_frames_are_served(client, admin, small_video):
    episode_id = upload(client, admin, small_video).json()["episodes"][0]["id"]
    assert client.post(f"/api/v1/episodes/{episode_id}/rerun", headers=admin).status_code == 409
    frame = client.get(f"/api/v1/episodes/{episode_id}/frames/11.jpg", headers=admin)
    assert frame.status_code == 200 and frame.headers["content-type"] == "image/jpeg" and frame.content[:2] == b"\xff\xd8"
    assert client.get(f"/api/v1/episodes/{episode_id}/frames/12.jpg", headers=admin).status_code == 404
    assert client.get(f"/api/v1/episodes/{episode_id}/poses", headers=admin).status_code == 404
    assert client.get("/api/v1/episodes/999/poses", headers=admin).status_code == 404


def test_delete_removes_the_rows_and_files_but_keeps_the_audit_trail(client, admin, small_video):
    first = upload(client, admin, small_video).json()
    second = upload(client, admin, small_video).json()
    data = client.app.state.settings.data_dir
    assert client.delete(f"/api/v1/videos/{first['id']}", headers=admin).status_code == 204
    assert _stored_videos(client)  # still used by the second upload
    assert not (data / "episodes" / str(first["episodes"][0]["id"])).exists()
    assert client.delete(f"/api/v1/videos/{second['id']}", headers=admin).status_code == 204
    assert _stored_videos(client) == [] and _count(client, Episode) == 0
    assert client.get(f"/api/v1/videos/{first['id']}", headers=admin).status_code == 404
    with session_scope(client.app.state.settings.database) as session:
        deleted = session.scalars(select(AuditEvent).where(AuditEvent.action == "delete")).all()
    assert sorted(e.video_id for e in deleted) == [first["id"], second["id"]]


def test_healthz_reports_each_dependency(client):
    response = client.get("/healthz")
    assert response.status_code == 200
    assert response.json() == {"status": "ok", "database": "ok", "broker": "ok", "storage": "ok"}


def test_healthz_says_which_dependency_is_down(client_for, tmp_path):
    from tests.service.conftest import make_settings

    settings = make_settings(tmp_path / "data", broker_url="redis://127.0.0.1:1/0")
    response = client_for(settings).get("/healthz")
    assert response.status_code == 503
    assert response.json()["broker"].startswith("unreachable") and response.json()["database"] == "ok"


def test_a_target_instrument_is_checked_and_kept_with_the_video(client, admin, small_video):
    bad = upload(client, admin, small_video, target="the left one")
    assert bad.status_code == 422 and bad.json()["detail"].startswith("target:")
    assert upload(client, admin, small_video, target="1e300,4").status_code == 422
    made = upload(client, admin, small_video, target=" 30.4, 20 ")
    assert made.status_code == 201 and made.json()["target"] == "30,20"
    folder = client.app.state.settings.data_dir / "episodes" / str(made.json()["episodes"][0]["id"])
    assert json.loads((folder / "episode.json").read_text())["target"] == "30,20"
    assert made.json()["episodes"][0]["target"] == "30,20"  # the episode takes the video's


def _set_status(client, episode_id: int, status: str) -> None:
    with session_scope(client.app.state.settings.database) as session:
        session.get(Episode, episode_id).status = status


def _episode_state(client, episode_id: int) -> tuple:
    """The episode's row target and status, its episode.json bytes and its audit trail."""
    folder = client.app.state.settings.data_dir / "episodes" / str(episode_id)
    with session_scope(client.app.state.settings.database) as session:
        episode = session.get(Episode, episode_id)
        events = session.scalars(select(AuditEvent.action).where(AuditEvent.episode_id == episode_id)).all()
        return episode.target, episode.status, (folder / "episode.json").read_bytes(), events


def test_a_rerun_with_a_target_changes_the_episode_its_folder_and_the_trail(client, admin, token_for, small_video):
    episode_id = upload(client, admin, small_video, target="30,20").json()["episodes"][0]["id"]
    folder = client.app.state.settings.data_dir / "episodes" / str(episode_id)
    url = f"/api/v1/episodes/{episode_id}/rerun"
    for target, expected, headers in [("10.4, 5", "10,5", token_for("reviewer")), ("AUTO", "auto", admin),
                                      (None, None, token_for("uploader"))]:
        _set_status(client, episode_id, "labeled")
        response = client.post(url, headers=headers, json={"target": target})
        assert response.status_code == 200, response.text
        assert (response.json()["target"], response.json()["status"]) == (expected, "queued")
        assert _episode_state(client, episode_id)[:2] == (expected, "queued")
        assert json.loads((folder / "episode.json").read_text())["target"] == expected
        events = client.get(f"/api/v1/episodes/{episode_id}/events", headers=admin).json()
        change, queued = events[-2:]
        assert change["action"] == "target" and change["detail"]["to"] == expected
        assert queued["detail"]["to"] == "queued"
    trail = [e["detail"] for e in events if e["action"] == "target"]
    assert [(d["from"], d["to"]) for d in trail] == [("30,20", "10,5"), ("10,5", "auto"), ("auto", None)]
    assert events[-4]["actor"] == "test admin"
    _set_status(client, episode_id, "failed")
    assert client.post(url, headers=admin).json()["target"] is None  # no body: rerun as it is
    assert client.post(url, headers=token_for("consumer"), json={"target": "1,1"}).status_code == 403


@pytest.mark.parametrize("target, message", [("64,10", "not a pixel of the 64x48 first frame"), ("-1,3", "not a pixel"),
                                             ("the left one", "target:"), (5, "string")])
def test_a_rerun_with_a_bad_target_changes_nothing(client, admin, small_video, target, message):
    episode_id = upload(client, admin, small_video).json()["episodes"][0]["id"]
    _set_status(client, episode_id, "failed")
    before = _episode_state(client, episode_id)
    response = client.post(f"/api/v1/episodes/{episode_id}/rerun", headers=admin, json={"target": target})
    assert response.status_code == 422 and message in str(response.json()["detail"])
    assert _episode_state(client, episode_id) == before


def test_a_rerun_with_a_target_while_running_changes_nothing(client, admin, small_video):
    episode_id = upload(client, admin, small_video, target="3,4").json()["episodes"][0]["id"]
    before = _episode_state(client, episode_id)
    assert before[:2] == ("3,4", "queued")
    response = client.post(f"/api/v1/episodes/{episode_id}/rerun", headers=admin, json={"target": "10,5"})
    assert response.status_code == 409 and "wait for it to finish" in response.json()["detail"]
    assert _episode_state(client, episode_id) == before


def test_a_starting_api_deletes_dead_uploads_but_not_one_in_progress(settings):
    import fcntl

    from api.storage import Storage

    storage = Storage(settings.data_dir)
    dead, alive = storage.upload_path(), storage.upload_path()
    dead.write_bytes(b"left by a killed process")
    with open(alive, "wb") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # as receive_upload holds it
        assert storage.clear_partial_uploads() == 1
        assert not dead.exists() and alive.exists()
    assert storage.clear_partial_uploads() == 1 and not alive.exists()
