"""Exports over REST: which episodes may go in, and a dataset built by a real worker and pulled back."""

from __future__ import annotations

import io
import json
import tarfile

import pytest

from api.db import session_scope
from api.models import Episode, Export
from api.storage import Storage
from tests.service.conftest import upload, wait_for


def _set_status(client, episode_id, status):
    with session_scope(client.app.state.settings.database) as session:
        session.get(Episode, episode_id).status = status


def test_only_accepted_episodes_go_in_unless_an_admin_names_labeled_ones(client, token_for, small_video):
    admin, consumer, reviewer = token_for("admin"), token_for("consumer"), token_for("reviewer")
    ids = [e["id"] for e in upload(client, admin, small_video, episodes="[[0, 4], [4, 8], [8, 12]]").json()["episodes"]]
    _set_status(client, ids[0], "accepted")
    _set_status(client, ids[1], "labeled")
    _set_status(client, ids[2], "rejected")
    url = "/api/v1/exports"
    assert client.post(url, headers=reviewer, json={"format": "lerobot"}).status_code == 403
    named = client.post(url, headers=consumer, json={"format": "lerobot", "episode_ids": [ids[0], ids[1]]})
    assert named.status_code == 409 and f"episode {ids[1]} is labeled" in named.json()["detail"]
    rejected = client.post(url, headers=admin, json={"format": "gr00t", "episode_ids": [ids[2]]})
    assert rejected.status_code == 409 and f"episode {ids[2]} is rejected" in rejected.json()["detail"]
    assert client.post(url, headers=consumer, json={"format": "lerobot", "episode_ids": [999]}).status_code == 404
    made = client.post(url, headers=admin, json={"format": "gr00t", "episode_ids": [ids[1], ids[0]]})
    assert made.status_code == 202 and made.json()["episode_ids"] == [ids[0], ids[1]]
    by_filter = client.post(url, headers=consumer, json={"format": "lerobot", "name": "ours"})
    assert by_filter.status_code == 202 and by_filter.json()["episode_ids"] == [ids[0]]
    assert by_filter.json()["status"] == "queued" and by_filter.json()["name"] == "ours"
    none = client.post(url, headers=consumer, json={"format": "lerobot", "filter": {"task": "tie a knot"}})
    assert none.status_code == 422 and "no episodes match" in none.json()["detail"]
    wider = client.post(url, headers=consumer, json={"format": "lerobot", "filter": {"status": "labeled"}})
    assert wider.status_code == 409
    assert client.post(url, headers=consumer, json={"format": "zip"}).status_code == 422
    listed = client.get(url, headers=consumer).json()
    assert listed["total"] == 2 and listed["items"][0]["id"] == by_filter.json()["id"]
    unbuilt = client.get(f"{url}/{by_filter.json()['id']}/archive", headers=consumer)
    assert unbuilt.status_code == 409 and "queued" in unbuilt.json()["detail"]


def test_the_camera_motion_mode_is_stored_and_shown_and_a_bad_one_is_422(client, token_for, small_video):
    admin = token_for("admin")
    episode_id = upload(client, admin, small_video).json()["episodes"][0]["id"]
    _set_status(client, episode_id, "accepted")
    url = "/api/v1/exports"
    default = client.post(url, headers=admin, json={"format": "lerobot"})
    assert default.status_code == 202 and default.json()["camera_motion"] == "split"
    dropped = client.post(url, headers=admin, json={"format": "gr00t", "camera_motion": "drop"}).json()
    assert client.get(f"{url}/{dropped['id']}", headers=admin).json()["camera_motion"] == "drop"
    with session_scope(client.app.state.settings.database) as session:
        assert session.get(Export, dropped["id"]).camera_motion == "drop"
    bad = client.post(url, headers=admin, json={"format": "lerobot", "camera_motion": "zigzag"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "camera_motion"]
    assert client.get(url, headers=admin).json()["total"] == 2


def _built(client, headers, body):
    """POSTs an export and waits for the worker: its public JSON once built or failed."""
    export_id = client.post("/api/v1/exports", headers=headers, json=body).json()["id"]
    return wait_for(lambda: (e := client.get(f"/api/v1/exports/{export_id}", headers=headers).json())["status"]
                    in ("built", "failed") and e, 300, "the export to be built")


@pytest.mark.services
def test_a_worker_builds_the_export_and_a_consumer_pulls_it_whole_or_in_ranges(settings, client_for, worker_for,
                                                                              synth_episode):
    from api.auth import create_token

    client = client_for(settings)
    with session_scope(settings.database) as session:
        admin = {"Authorization": f"Bearer {create_token(session, 'admin', 'lab admin')}"}
        consumer = {"Authorization": f"Bearer {create_token(session, 'consumer', 'trainer')}"}
    worker_for(settings)
    clip = synth_episode(frames=12, needle=True, seed=3)
    video = upload(client, admin, clip / "video.mp4", camera=(clip / "camera.json").read_text()).json()
    episode_id = video["episodes"][0]["id"]
    wait_for(lambda: client.get(f"/api/v1/episodes/{episode_id}", headers=admin).json()["status"] == "labeled",
             300, "the episode to be labeled")
    assert client.post(f"/api/v1/episodes/{episode_id}/review", headers=admin,
                       json={"decision": "accept"}).status_code == 201
    export = _built(client, consumer, {"format": "lerobot"})
    export_id = export["id"]
    assert export["status"] == "built", export["error"]
    manifest = export["manifest"]
    assert manifest["total_episodes"] == 1 and manifest["format"] == "lerobot"
    # The camera stage found the synthetic camera still: split (the default) exports the episode whole.
    assert export["camera_motion"] == manifest["config"]["camera_motion"] == "split"
    assert [(e["start"], e["end"], e["part"], e["parts"]) for e in manifest["episodes"]] == [(0, 12, 0, 1)]
    assert all("source" not in e and "video" not in e for e in manifest["episodes"])

    info = client.get(f"/api/v1/exports/{export_id}/files/meta/info.json", headers=consumer)
    assert info.status_code == 200 and info.json()["codebase_version"] == "v3.0"
    for path in ("../../../etc/passwd", "meta/../../dataset.tar", "%2e%2e/%2e%2e/etc/passwd", "meta"):
        assert client.get(f"/api/v1/exports/{export_id}/files/{path}", headers=consumer).status_code == 404

    archive = client.get(f"/api/v1/exports/{export_id}/archive", headers=consumer)
    assert archive.status_code == 200 and len(archive.content) == export["archive_bytes"]
    with tarfile.open(fileobj=io.BytesIO(archive.content)) as tar:
        names = set(tar.getnames())
        assert "dataset/meta/info.json" in names and "dataset/manifest.json" in names
        assert json.load(tar.extractfile("dataset/meta/info.json")) == info.json()
    half = len(archive.content) // 2
    resumed = client.get(f"/api/v1/exports/{export_id}/archive", headers={**consumer, "Range": f"bytes={half}-"})
    assert resumed.status_code == 206 and resumed.content == archive.content[half:]

    # Say the endoscope turned before frame 6: no still stretch of 10 frames is left, so the
    # worker's split and drop builds fail saying why, and keep exports the episode whole.
    motion = Storage(settings.data_dir).episode_dir(episode_id) / "camera_motion.json"
    motion.write_text(json.dumps({**json.loads(motion.read_text()), "moved_frames": [6]}))
    kept = _built(client, consumer, {"format": "gr00t", "camera_motion": "keep"})
    assert kept["status"] == "built" and kept["camera_motion"] == kept["manifest"]["config"]["camera_motion"] == "keep"
    assert [(e["start"], e["end"]) for e in kept["manifest"]["episodes"]] == [(0, 12)]
    for mode, fix in (("drop", "--camera-motion split exports"), ("split", "lower --min-frames")):
        failed = _built(client, consumer, {"format": "lerobot", "camera_motion": mode})
        assert failed["status"] == "failed" and "leaves nothing to export" in failed["error"] and fix in failed["error"]
