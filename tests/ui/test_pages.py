"""The pages in process: login with a session cookie, CSRF on every state change, pages behind the login."""

from __future__ import annotations

import re

from tests.service.conftest import client_for, make_settings, small_video, upload  # noqa: F401 (fixtures)


def _login(client, secret: str):
    page = client.get("/login")
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    return client.post("/login", data={"token": secret, "csrf": csrf, "next": "/upload"}, follow_redirects=False)


def _token(settings, role="reviewer") -> str:
    from api.auth import create_token
    from api.db import session_scope

    with session_scope(settings.database) as session:
        return create_token(session, role, f"{role} one")


def test_pages_need_a_login_and_the_session_cookie_is_http_only_and_same_site(client_for, tmp_path):
    settings = make_settings(tmp_path / "data")
    client = client_for(settings)
    for path in ("/", "/upload", "/episodes/1"):
        response = client.get(path, follow_redirects=False)
        assert response.status_code == 303 and response.headers["location"] == f"/login?next={path}"
    assert _login(client, "svl_wrong").headers["location"].startswith("/login?next=/upload&error=")
    response = _login(client, _token(settings))
    assert response.status_code == 303 and response.headers["location"] == "/upload"
    cookie = next(v for k, v in response.headers.multi_items() if k == "set-cookie" and v.startswith("svl_session="))
    assert "HttpOnly" in cookie and "SameSite=strict" in cookie
    page = client.get("/")
    assert page.status_code == 200 and "reviewer one" in page.text and "<table id=\"episodes\"" in page.text
    assert client.get("/static/review.js").status_code == 200
    assert "http" not in re.sub(r'href="/[^"]*"', "", client.get("/upload").text).replace("http-equiv", "")


def test_cookie_sessions_need_the_csrf_header_for_state_changes(client_for, tmp_path, small_video):
    settings = make_settings(tmp_path / "data")
    client = client_for(settings)
    _login(client, _token(settings, "admin"))
    assert client.get("/api/v1/episodes").status_code == 200  # reading needs no CSRF token
    form = {"instrument": "lnd", "task": "pick up the needle"}
    with open(small_video, "rb") as f:
        forged = client.post("/api/v1/videos", data=form, files={"file": ("v.mp4", f, "video/mp4")})
    assert forged.status_code == 403 and "X-CSRF-Token" in forged.json()["detail"]
    csrf = client.cookies["svl_csrf"]
    with open(small_video, "rb") as f:
        sent = client.post("/api/v1/videos", data=form, files={"file": ("v.mp4", f, "video/mp4")},
                           headers={"X-CSRF-Token": csrf})
    assert sent.status_code == 201
    assert client.post("/logout", data={"csrf": "wrong"}).status_code == 403
    assert client.post("/logout", data={"csrf": csrf}, follow_redirects=False).status_code == 303
    assert client.get("/", follow_redirects=False).status_code == 303


def test_a_login_never_redirects_off_the_site(client_for, tmp_path):
    settings = make_settings(tmp_path / "data")
    client = client_for(settings)
    page = client.get("/login?next=//evil.example/x")
    assert 'name="next" value="/"' in page.text
    csrf = re.search(r'name="csrf" value="([^"]+)"', page.text).group(1)
    response = client.post("/login", data={"token": _token(settings), "csrf": csrf, "next": "https://evil.example"},
                           follow_redirects=False)
    assert response.headers["location"] == "/"


def test_the_3d_view_answers_503_when_it_is_not_running(client_for, tmp_path, small_video):
    settings = make_settings(tmp_path / "data")
    client = client_for(settings)
    headers = {"Authorization": f"Bearer {_token(settings, 'admin')}"}
    episode = upload(client, headers, small_video).json()["episodes"][0]["id"]
    response = client.post(f"/api/v1/episodes/{episode}/view3d", headers=headers)
    assert response.status_code == 503 and "SURGVIL_VIEWER_PORT" in response.json()["detail"]


def test_the_review_page_offers_choosing_the_instrument_to_the_roles_that_may_relabel(client_for, tmp_path,
                                                                                   small_video):
    settings = make_settings(tmp_path / "data")
    client = client_for(settings)
    episode = upload(client, {"Authorization": f"Bearer {_token(settings, 'admin')}"}, small_video).json()
    for role, offered in [("reviewer", True), ("uploader", True), ("admin", True), ("consumer", False)]:
        _login(client, _token(settings, role))
        page = client.get(f"/episodes/{episode['episodes'][0]['id']}")
        assert page.status_code == 200 and ('id="choose-target"' in page.text) is offered, role
