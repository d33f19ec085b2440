"""A reviewer's session in headless chromium against the real service (API, worker, 3D view):
upload through the form, watch the episodes get labelled, review them, decide in the 3D view."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import wait_for

pytestmark = [pytest.mark.browser, pytest.mark.services]
SHOTS = Path(os.environ.get("SURGVIL_SCREENSHOTS", Path(tempfile.gettempdir()) / "surgvil-screenshots"))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def service(tmp_path):
    """`surgvil-label serve` with its worker and 3D view; yields (base url, admin token, environment)."""
    env = {**os.environ, "SURGVIL_DATA_DIR": str(tmp_path / "data"), "SURGVIL_PORT": str(_free_port()),
           "SURGVIL_VIEWER_PORT": str(_free_port()), "SURGVIL_DEMO": "false", "SURGVIL_DEVICE": "cpu",
           "OMP_NUM_THREADS": "1"}
    token = subprocess.run([sys.executable, "-m", "surgvil_label", "token", "create", "--role", "admin", "--name",
                            "annotator ann"], env=env, capture_output=True, text=True, check=True).stdout.strip()
    serve = subprocess.Popen([sys.executable, "-m", "surgvil_label", "serve"], env=env,
                             stdout=open(tmp_path / "serve.log", "w"), stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{env['SURGVIL_PORT']}"
    wait_for(lambda: _status(f"{base}/healthz") == 200, 60, "the service to start")
    yield base, token, env
    serve.terminate()
    serve.wait(timeout=60)


def _status(url):
    try:
        return httpx.get(url, timeout=2).status_code
    except httpx.HTTPError:
        return None


@pytest.fixture
def browser(tmp_path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    if not (shutil.which("chromium") and shutil.which("chromedriver")):
        pytest.fail("chromium and chromedriver are missing: run scripts/system-deps.sh --test as root")
    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium")
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 f"--user-data-dir={tmp_path / 'chromium'}", "--window-size=1400,1000"):
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver")), options=options)
    driver.implicitly_wait(0)
    yield driver
    driver.quit()


def _shot(driver, name):
    SHOTS.mkdir(parents=True, exist_ok=True)
    driver.save_screenshot(str(SHOTS / f"{name}.png"))


def _text(driver, css):
    from selenium.webdriver.common.by import By

    found = driver.find_elements(By.CSS_SELECTOR, css)
    return found[0].text if found else ""


def test_upload_review_and_decide_in_the_browser_and_in_the_3d_view(service, browser, synth_episode):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.support.ui import Select

    base, token, _ = service
    clip = synth_episode(frames=12, needle=True, seed=3)
    d = browser
    d.get(f"{base}/upload")
    assert "/login" in d.current_url
    d.find_element(By.ID, "token").send_keys(token)
    d.find_element(By.ID, "login").click()
    wait_for(lambda: d.current_url.endswith("/upload"), 10, "the upload page after logging in")

    d.find_element(By.ID, "file").send_keys(str(clip / "video.mp4"))
    d.find_element(By.ID, "task").send_keys("pick up the needle")
    d.find_element(By.CSS_SELECTOR, "input[value=given]").click()
    d.find_element(By.ID, "camera").send_keys((clip / "camera.json").read_text())
    d.find_element(By.ID, "episodes").send_keys("0-6, 6-40")
    d.find_element(By.ID, "submit").click()
    wait_for(lambda: "outside" in _text(d, "#message"), 20, "the form to show the range error")
    d.find_element(By.ID, "episodes").clear()
    d.find_element(By.ID, "episodes").send_keys("0-6, 6-12")
    d.find_element(By.ID, "submit").click()
    wait_for(lambda: "2 episode(s) queued" in _text(d, "#message"), 30, "the upload to be accepted")
    _shot(d, "1-uploaded")

    d.find_element(By.ID, "to-episodes").click()
    # One script call reads the table at one instant: the list re-renders every 2 s.
    rows = lambda: d.execute_script(
        "return [...document.querySelectorAll('#episodes tbody tr')].map(r => r.dataset.status)")
    wait_for(lambda: len(rows()) == 2, 20, "two rows")
    seen = set()
    wait_for(lambda: seen.update(rows()) or rows() == ["labeled", "labeled"], 400, "both episodes labelled")
    assert seen & {"queued", "segmenting", "fitting"}, "the list showed the episodes running, live"
    _shot(d, "2-episodes")

    first, second = sorted(d.execute_script(
        "return [...document.querySelectorAll('#episodes tbody tr')].map(r => Number(r.dataset.id))"))
    d.get(f"{base}/episodes/{first}")
    wait_for(lambda: _text(d, "#frame-label") == "frame 1 / 6", 20, "the review page to load")
    body = d.find_element(By.TAG_NAME, "body")
    body.send_keys(Keys.ARROW_RIGHT)
    body.send_keys(Keys.ARROW_RIGHT)
    wait_for(lambda: _text(d, "#frame-label") == "frame 3 / 6", 5, "two steps")
    assert "/overlay/2.jpg" in d.find_element(By.ID, "frame").get_attribute("src")
    assert d.execute_script("return document.getElementById('frame').naturalWidth") == 320
    _shot(d, "3-review")
    d.find_element(By.ID, "reject").click()
    wait_for(lambda: "reason" in _text(d, "#decision-message"), 5, "a reason to be asked for")
    Select(d.find_element(By.ID, "reason")).select_by_visible_text("wrong jaw or wrist angles")
    d.find_element(By.ID, "reason-text").send_keys("from frame 3")
    d.find_element(By.ID, "reject").click()
    wait_for(lambda: _text(d, "#status") == "rejected", 10, "the rejection")
    assert "wrong jaw or wrist angles: from frame 3" in _text(d, "#history")

    d.find_element(By.ID, "next-episode").click()
    wait_for(lambda: d.current_url.endswith(f"/episodes/{second}") and _text(d, "#frame-label"), 20, "the next one")
    d.find_element(By.TAG_NAME, "body").send_keys("a")
    wait_for(lambda: _text(d, "#status") == "accepted", 10, "the acceptance")

    d.find_element(By.ID, "open-3d").click()
    wait_for(lambda: len(d.window_handles) == 2, 10, "the 3D view to open")
    d.switch_to.window(d.window_handles[1])
    accept = wait_for(lambda: next((b for b in d.find_elements(By.TAG_NAME, "button") if b.text.strip() == "Accept"),
                                   None), 60, "the 3D view's Accept button")
    _shot(d, "4-3d-view")
    accept.click()
    headers = {"Authorization": f"Bearer {token}"}
    reviews = lambda: [e for e in httpx.get(f"{base}/api/v1/episodes/{second}/events", headers=headers).json()
                       if e["action"] == "review"]
    wait_for(lambda: len(reviews()) == 2, 15, "the 3D view's decision in the database")
    assert all(e["actor"] == "annotator ann" and e["detail"]["decision"] == "accept" for e in reviews())
    first_events = httpx.get(f"{base}/api/v1/episodes/{first}/events", headers=headers).json()
    assert [e["detail"]["decision"] for e in first_events if e["action"] == "review"] == ["reject"]
