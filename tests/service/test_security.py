"""Nobody in where they do not belong: every route needs a token, every role gets only its actions,
and what a client names (file names, paths) is never used as a path."""

from __future__ import annotations

import re

import pytest

from api.auth import allows
from api.models import Role, Video
from api.routes import episodes, exports, tokens, videos
from api.db import session_scope
from tests.service.conftest import upload

PUBLIC = {"/healthz"}


def _routes(app):
    """(method, path with ids filled in, the action it needs) for every route of the OpenAPI schema under /api."""
    needs = {}
    for module in (episodes, exports, tokens, videos):
        for route in module.router.routes:
            actions = [d.call.action for d in route.dependant.dependencies if hasattr(d.call, "action")]
            assert len(actions) == 1, f"{route.path} does not require exactly one role action: {actions}"
            for method in route.methods:
                needs[method.lower(), f"/api/v1{route.path}".replace(":path", "")] = actions[0]
    schema = app.openapi()["paths"]
    documented = {(m, p) for p, ops in schema.items() if p.startswith("/api/") for m in ops}
    assert documented == set(needs), "every API route is in the OpenAPI schema and guarded"
    for (method, path), action in sorted(needs.items()):
        yield method, re.sub(r"\{(\w+)\}", lambda m: "meta/info.json" if m.group(1) == "path" else "1", path), action


def test_every_api_route_needs_a_token_and_refuses_the_wrong_roles(client, token_for):
    tokens = {role: token_for(role) for role in Role}
    routes = list(_routes(client.app))
    assert len(routes) >= 20
    for method, path, action in routes:
        assert client.request(method, path).status_code == 401, (method, path)
        bad = client.request(method, path, headers={"Authorization": "Bearer svl_not-a-token"})
        assert bad.status_code == 401, (method, path)
        for role, headers in tokens.items():
            status = client.request(method, path, headers=headers).status_code
            if allows(role, action):
                assert status != 403, (method, path, role)
            else:
                assert status == 403, (method, path, role, status)


def test_only_health_login_and_static_pages_answer_without_a_login(client):
    open_paths = {r.path for r in client.app.routes if getattr(r, "path", "").startswith("/")
                  and client.get(r.path.replace("{episode_id}", "1"), follow_redirects=False).status_code == 200}
    assert open_paths <= PUBLIC | {"/login", "/docs", "/openapi.json", "/docs/oauth2-redirect", "/redoc"}


HOSTILE_NAMES = ["../../etc/passwd", "a\x00b.mp4", "x" * 10000 + ".mp4", "C:\\\\Windows\\\\win.ini", "/etc/shadow",
                 "..", "<script>alert(1)</script>.mp4"]


@pytest.mark.parametrize("name", HOSTILE_NAMES)
def test_client_file_names_are_only_displayed_never_used_as_paths(client, admin, small_video, name, tmp_path):
    with open(small_video, "rb") as f:
        response = client.post("/api/v1/videos", headers=admin, data={"instrument": "lnd", "task": "t"},
                               files={"file": (name, f, "text/plain")})  # the content type is not trusted either
    assert response.status_code == 201, response.text
    body = response.json()
    assert "/" not in body["filename"] and "\\" not in body["filename"] and "\x00" not in body["filename"]
    assert 0 < len(body["filename"]) <= 255
    data = client.app.state.settings.data_dir
    stored = [p for p in data.rglob("*") if p.is_file() and p.parent.parent.name == "videos"]
    assert [p.name for p in stored] == [f"{body['sha256']}.mp4"]
    with session_scope(client.app.state.settings.database) as session:
        assert session.get(Video, body["id"]).path == f"videos/{body['sha256'][:2]}/{body['sha256']}.mp4"


def test_a_video_is_recognised_by_its_content_not_its_name_or_type(client, admin, tmp_path):
    fake = tmp_path / "clip.mp4"
    fake.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(4096))  # an mp4 header and nothing behind it
    with open(fake, "rb") as f:
        response = client.post("/api/v1/videos", headers=admin, data={"instrument": "lnd", "task": "t"},
                               files={"file": ("clip.mp4", f, "video/mp4")})
    assert response.status_code == 422


def test_the_service_refuses_to_listen_beyond_loopback_with_unsafe_settings(tmp_path):
    from api.config import Settings, UnsafeSettings

    safe = Settings(data_dir=tmp_path, host="127.0.0.1")
    safe.check_exposure()
    for unsafe, complaint in [
        ({"host": "0.0.0.0", "database_url": "postgresql+psycopg://surgvil@db/surgvil"}, "password"),
        ({"host": "0.0.0.0", "database_url": "postgresql+psycopg://postgres:postgres@db/x"}, "password"),
        ({"host": "10.0.0.5", "database_url": "postgresql+psycopg://u:s3cret-9@db/x", "viewer_host": "0.0.0.0"},
         "3D view"),
        ({"viewer_host": "192.168.1.4"}, "3D view"),
    ]:
        with pytest.raises(UnsafeSettings, match=complaint):
            Settings(data_dir=tmp_path, **unsafe).check_exposure()
    Settings(data_dir=tmp_path, host="0.0.0.0", database_url="postgresql+psycopg://u:s3cret-9@db/x").check_exposure()
    Settings(data_dir=tmp_path, viewer_host="0.0.0.0", viewer_port=0).check_exposure()  # the view is off
