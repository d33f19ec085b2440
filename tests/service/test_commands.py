"""`surgvil-label token`, `serve` and `worker` as a user runs them."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys

import httpx
import pytest

from tests.service.conftest import wait_for


def _cli(env, *args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "surgvil_label", *args], env=env, capture_output=True, text=True,
                          timeout=120)


@pytest.fixture
def env(tmp_path):
    return {**os.environ, "SURGVIL_DATA_DIR": str(tmp_path / "data"), "OMP_NUM_THREADS": "1"}


def test_token_create_prints_a_token_that_the_api_accepts_for_its_role(env, tmp_path, client_for):
    from tests.service.conftest import make_settings

    made = _cli(env, "token", "create", "--role", "reviewer", "--name", "annotator 1")
    assert made.returncode == 0, made.stderr
    secret = made.stdout.strip()
    assert re.fullmatch(r"svl_[A-Za-z0-9_-]{40,}", secret)
    client = client_for(make_settings(tmp_path / "data"))
    headers = {"Authorization": f"Bearer {secret}"}
    assert client.get("/api/v1/episodes", headers=headers).status_code == 200
    assert client.post("/api/v1/tokens", headers=headers, json={"role": "admin", "name": "x"}).status_code == 403
    listed = _cli(env, "token", "list")
    assert "reviewer\tannotator 1\tactive" in listed.stdout
    assert _cli(env, "token", "revoke", listed.stdout.split()[0]).returncode == 0
    assert client.get("/api/v1/episodes", headers=headers).status_code == 401
    bad = _cli(env, "token", "create", "--role", "reviewer", "--name", " ")
    assert bad.returncode == 2 and "needs a name" in bad.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _children(pid: int) -> list[int]:
    path = f"/proc/{pid}/task/{pid}/children"
    return [int(p) for p in open(path).read().split()] if os.path.exists(path) else []


@pytest.mark.services
def test_serve_starts_the_api_and_a_worker_prints_an_admin_token_once_and_uploads_the_demo(env):
    port = _free_port()
    env = {**env, "SURGVIL_PORT": str(port), "SURGVIL_DEMO": "true", "SURGVIL_VIEWER_PORT": "0"}
    base = f"http://127.0.0.1:{port}"

    def start():
        return subprocess.Popen([sys.executable, "-m", "surgvil_label", "serve"], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)

    serve = start()
    try:
        first = serve.stdout.readline()
        token = re.search(r"svl_[A-Za-z0-9_-]+", first).group(0)
        headers = {"Authorization": f"Bearer {token}"}
        wait_for(lambda: _get(f"{base}/healthz") == 200, 60, "the API to answer")
        (worker,) = _children(serve.pid)  # serve runs one worker process
        assert "worker" in open(f"/proc/{worker}/cmdline").read()
        videos = wait_for(lambda: httpx.get(f"{base}/api/v1/videos", headers=headers).json()["items"], 120,
                          "the demo upload")
        assert videos[0]["filename"] == "demo.mp4" and videos[0]["episodes"][0]["status"] != "uploaded"
    finally:
        serve.terminate()
        serve.wait(timeout=60)
    assert serve.returncode == 0  # stopped by its own shutdown, which stops the worker, not killed by the signal
    wait_for(lambda: not os.path.exists(f"/proc/{worker}"), 30, "the worker to stop with serve")
    again = start()
    try:
        line = again.stdout.readline()
        assert "admin token" not in line and "API on" in line
        wait_for(lambda: _get(f"{base}/healthz") == 200, 60, "the API to answer again")
        assert len(httpx.get(f"{base}/api/v1/videos", headers=headers).json()["items"]) == 1
    finally:
        again.terminate()
        again.wait(timeout=60)


def _get(url: str) -> int | None:
    try:
        return httpx.get(url, timeout=2).status_code
    except httpx.HTTPError:
        return None
