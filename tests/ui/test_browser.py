"""A reviewer's session in headless chromium against the real service (API, worker, 3D view):
upload through the form, watch the episodes get labelled, review them, decide in the 3D view;
and choosing the target instrument by a click, on the upload page and on the review page."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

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
    yield from _serve(tmp_path, SURGVIL_VIEWER_PORT=str(_free_port()))


@pytest.fixture
def api_alone(tmp_path):
    """The same without worker or 3D view: episodes stay in the states a test gives them."""
    yield from _serve(tmp_path, "--no-worker", SURGVIL_VIEWER_PORT="0")


def _serve(tmp_path, *flags, **environment):
    env = {**os.environ, "SURGVIL_DATA_DIR": str(tmp_path / "data"), "SURGVIL_PORT": str(_free_port()),
           "SURGVIL_DEMO": "false", "SURGVIL_DEVICE": "cpu", "OMP_NUM_THREADS": "1", **environment}
    token = subprocess.run([sys.executable, "-m", "surgvil_label", "token", "create", "--role", "admin", "--name",
                            "annotator ann"], env=env, capture_output=True, text=True, check=True).stdout.strip()
    serve = subprocess.Popen([sys.executable, "-m", "surgvil_label", "serve", *flags], env=env,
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


def _login(driver, base, token, path):
    from selenium.webdriver.common.by import By

    driver.get(f"{base}{path}")
    driver.find_element(By.ID, "token").send_keys(token)
    driver.find_element(By.ID, "login").click()
    _wait_for_page(driver, path, f"{path} after logging in")


def _wait_for_page(driver, path, what):
    """Waits until the browser shows the page at `path`, loaded.

    The login page's own address ends in ?next=<path>: only the path itself shows the login went through.
    """
    wait_for(lambda: urlsplit(driver.current_url).path == path
             and driver.execute_script("return document.readyState") == "complete", 10, what)


def _click_pixel(driver, node, x, y, width, height):
    """Clicks the middle of pixel (x, y) of the width x height picture `node` shows, at the size it is displayed."""
    from selenium.webdriver.common.action_chains import ActionChains

    # Wholly in view: the actions' origin is the middle of the element's visible part.
    shown_w, shown_h = driver.execute_script("arguments[0].scrollIntoView({block: 'center'}); "
                                             "const r = arguments[0].getBoundingClientRect(); "
                                             "return [r.width, r.height]", node)
    assert shown_w != width, "the picture is displayed scaled, so the click tests the scaling"
    dx, dy = (x + 0.5) * shown_w / width - shown_w / 2, (y + 0.5) * shown_h / height - shown_h / 2
    ActionChains(driver).move_to_element_with_offset(node, round(dx), round(dy)).click().perform()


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
    _wait_for_page(d, "/upload", "the upload page after logging in")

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


def test_a_click_on_the_uploaded_videos_first_frame_sets_the_target_pixel(api_alone, browser, synth_episode,
                                                                          tmp_path):
    from selenium.webdriver.common.by import By

    from surgvil_label.video import read_frame

    base, token, _ = api_alone
    video = synth_episode(frames=12, needle=True, seed=3) / "video.mp4"  # 320x180 H.264, as the project writes
    not_a_video = tmp_path / "notes.mp4"
    not_a_video.write_text("not a video at all")
    d = browser
    _login(d, base, token, "/upload")
    d.find_element(By.ID, "file").send_keys(str(not_a_video))
    wait_for(lambda: "cannot decode" in _text(d, "#first-frame-hint.error"), 20, "the hint that it cannot decode")
    d.find_element(By.ID, "file").send_keys(str(video))
    wait_for(lambda: "Click the instrument" in _text(d, "#first-frame-hint"), 20,
             f"chromium to decode the first frame (hint: {_text(d, '#first-frame-hint')!r})")
    canvas = d.find_element(By.ID, "first-frame")
    size, mean = d.execute_script("const c = arguments[0], px = c.getContext('2d').getImageData(0, 0, c.width, c.height)"
                                  ".data; let s = [0, 0, 0]; for (let i = 0; i < px.length; i += 4) "
                                  "for (let k = 0; k < 3; k++) s[k] += px[i + k]; "
                                  "return [[c.width, c.height], s.map((v) => v / (px.length / 4))]", canvas)
    assert size == [320, 180]
    expected = read_frame(video, 0).reshape(-1, 3).mean(0)  # PyAV's decode of the same frame
    assert max(abs(a - b) for a, b in zip(mean, expected)) < 4, f"not the first frame: mean RGB {mean} != {expected}"
    _click_pixel(d, canvas, 201, 37, 320, 180)
    assert d.find_element(By.ID, "target").get_attribute("value") == "201,37"
    _shot(d, "5-upload-target")
    d.find_element(By.ID, "task").send_keys("pick up the needle")
    d.find_element(By.ID, "submit").click()
    wait_for(lambda: "1 episode(s) queued" in _text(d, "#message"), 30, "the upload to be accepted")
    stored = httpx.get(f"{base}/api/v1/videos", headers={"Authorization": f"Bearer {token}"}).json()["items"][0]
    assert stored["target"] == stored["episodes"][0]["target"] == "201,37"


def test_choosing_the_instrument_on_the_review_page_labels_the_episode_again_with_it(api_alone, browser,
                                                                                     synth_episode):
    from selenium.webdriver.common.by import By

    from api.config import Settings
    from api.db import session_scope
    from api.models import Episode

    base, token, env = api_alone
    headers = {"Authorization": f"Bearer {token}"}
    clip = synth_episode(frames=12, tools=2, seed=5)
    with open(clip / "video.mp4", "rb") as f:
        made = httpx.post(f"{base}/api/v1/videos", headers=headers, files={"file": ("clip.mp4", f, "video/mp4")},
                          data={"instrument": "lnd", "task": "pick up the needle", "target": "auto"})
    episode_id = made.json()["episodes"][0]["id"]
    with session_scope(Settings(data_dir=Path(env["SURGVIL_DATA_DIR"])).database) as session:
        episode = session.get(Episode, episode_id)
        episode.status = "failed"  # no worker here: its run ended, it may run again
        # As an earlier run's summary left it (`pipeline.quality_summary`): frames 0-4 and 9 touching.
        episode.quality = {"instruments": 2, "target": 1, "target_touching": [[0, 4], [9, 9]]}
    d = browser
    _login(d, base, token, f"/episodes/{episode_id}")
    wait_for(lambda: _text(d, "#status") == "failed", 20, "the review page to load")
    assert _text(d, "#target").startswith("auto")
    # Numbered as the frame slider numbers them.
    assert "the target touches another instrument in frames 1–5, 10: check its split there" in _text(d, "#summary")
    d.find_element(By.ID, "choose-target").click()
    frame = d.find_element(By.ID, "frame")
    assert frame.get_attribute("src").endswith(f"/episodes/{episode_id}/frames/0.jpg")
    wait_for(lambda: d.execute_script("return arguments[0].complete && arguments[0].naturalWidth", frame) == 320, 10,
             "the first frame")
    _click_pixel(d, frame, 250, 99, 320, 180)
    wait_for(lambda: "250,99" in _text(d, "#choose-hint"), 5, "the chosen point")
    _shot(d, "6-review-target")
    d.find_element(By.ID, "target-confirm").click()
    wait_for(lambda: _text(d, "#status") == "queued", 10, "the episode to be queued again")
    assert "250,99" in _text(d, "#target")
    episode = httpx.get(f"{base}/api/v1/episodes/{episode_id}", headers=headers).json()
    assert (episode["target"], episode["status"]) == ("250,99", "queued")
    folder = Path(env["SURGVIL_DATA_DIR"]) / "episodes" / str(episode_id)
    assert json.loads((folder / "episode.json").read_text())["target"] == "250,99"
    events = httpx.get(f"{base}/api/v1/episodes/{episode_id}/events", headers=headers).json()
    assert [(e["actor"], e["detail"]) for e in events if e["action"] == "target"] == [
        ("annotator ann", {"from": "auto", "to": "250,99"})]
