"""The viser 3D review view on a tiny labelled synthetic episode: scene, timeline, decisions, browser."""

import json
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import viser.transforms as vtf

from surgvil_label import pipeline
from surgvil_label.instruments import JOINT_NAMES, load_instrument
from surgvil_label.instruments.kinematics import geom_poses
from surgvil_label.video import Camera
from ui.viewer import NO_EPISODE, EpisodeViewer

FLAGGED = 3  # the frame the fixture marks low-confidence


@pytest.fixture(scope="module")
def data_dir(synth_episode, tmp_path_factory):
    """A data folder with episode 1: an 8-frame needle clip whose poses.json is its ground truth."""
    clip = synth_episode(frames=8, width=320, height=180, seed=5, needle=True)
    data = tmp_path_factory.mktemp("viewer") / "data"
    folder = data / "episodes" / "1"
    pipeline.create_episode(folder, clip / "video.mp4", "lnd", "pick up the needle", Camera.load(clip / "camera.json"))
    poses = json.loads((clip / "gt.json").read_text())
    for f in poses["frames"]:
        f.update(confidence=1.0, flags=[], quality={"dice": 1.0})
    poses["frames"][FLAGGED].update(confidence=0.3, flags=["low_confidence"])
    poses["low_confidence_frames"] = [FLAGGED]
    (folder / "poses.json").write_text(json.dumps(poses))
    (folder / "needle.json").write_text(json.dumps({"frame": 0, "needle": poses["needle"], "reason": None}))
    return data


@pytest.fixture
def decisions():
    return []


@pytest.fixture
def viewer(data_dir, decisions):
    viewer = EpisodeViewer(data_dir, port=0, decide=lambda *args: decisions.append(args))
    viewer.start()
    yield viewer
    viewer.stop()


def expected_geom_poses(data_dir, frame):
    """(G, 4, 4) geom poses of one frame straight from poses.json and the kinematics."""
    f = json.loads((data_dir / "episodes" / "1" / "poses.json").read_text())["frames"][frame]
    T = torch.tensor([f["T_camera_shaft"]], dtype=torch.float64)
    joints = torch.tensor([[f["joints"][n] for n in JOINT_NAMES]], dtype=torch.float64)
    return geom_poses(load_instrument("lnd"), T, joints)[0].numpy()


def assert_geoms_at(viewer, data_dir, frame):
    expected = expected_geom_poses(data_dir, frame)
    for handle, T in zip(viewer.nodes.geoms, expected, strict=True):
        np.testing.assert_allclose(handle.position, T[:3, 3], atol=1e-9)
        R = vtf.SO3(np.asarray(handle.wxyz)).as_matrix()
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-6)


def test_show_builds_the_scene_at_the_first_frame(viewer, data_dir):
    assert viewer.current_episode is None
    viewer.show(1, "annotator")
    assert viewer.current_episode == 1 and viewer.frame == 0
    assert len(viewer.nodes.geoms) == len(load_instrument("lnd").geoms)
    assert_geoms_at(viewer, data_dir, 0)

    image = viewer.nodes.frustum.image
    assert image.dtype == np.uint8 and image.shape == (180, 320, 3) and image.std() > 5  # a real frame, not blank
    camera = json.loads((data_dir / "episodes" / "1" / "camera.json").read_text())
    assert viewer.nodes.frustum.aspect == pytest.approx(camera["width"] / camera["height"])
    assert viewer.nodes.frustum.fov == pytest.approx(2 * np.arctan(camera["height"] / (2 * camera["fy"])))

    tips = np.array([f["tip_camera"] for f in json.loads((data_dir / "episodes/1/poses.json").read_text())["frames"]])
    segments = viewer.nodes.trajectory.points
    np.testing.assert_allclose(segments[:, 0], tips[:-1], atol=1e-6)
    np.testing.assert_allclose(segments[:, 1], tips[1:], atol=1e-6)
    colors = viewer.nodes.trajectory.colors
    flagged = [i for i in range(len(segments)) if FLAGGED in (i, i + 1)]
    assert all((colors[i] != colors[0]).any() for i in flagged)  # the low-confidence frame shows in its own colour
    assert "Frame 1 / 8" in viewer.controls.header.content and "pick up the needle" in viewer.controls.header.content


def test_the_slider_moves_the_instrument(viewer, data_dir):
    viewer.show(1, "annotator")
    viewer.controls.slider.value = 1
    assert viewer.frame == 1
    assert_geoms_at(viewer, data_dir, 1)
    viewer.controls.slider.value = FLAGGED
    assert_geoms_at(viewer, data_dir, FLAGGED)
    assert "low_confidence" in viewer.controls.header.content and "0.30" in viewer.controls.header.content


def test_play_advances_the_frames(viewer):
    viewer.show(1, "annotator")
    viewer.controls.play.value = True
    deadline = time.monotonic() + 5.0
    while viewer.frame < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    viewer.controls.play.value = False
    assert viewer.frame >= 2


def test_accept_and_reject_call_decide(viewer, decisions):
    viewer.show(1, "annotator")
    viewer.controls.accept.value = True  # what a click does: viser runs on_click callbacks on assignment
    assert decisions == [(1, "accept", None, "annotator")]
    assert "accepted" in viewer.controls.status.content

    viewer.controls.reject.value = True
    assert len(decisions) == 1, "a rejection without a reason must not be recorded"
    assert "needs a reason" in viewer.controls.status.content

    viewer.controls.reason.value = "  jaw angle wrong from frame 4 "
    viewer.controls.reject.value = True
    assert decisions[-1] == (1, "reject", "jaw angle wrong from frame 4", "annotator")
    assert "rejected" in viewer.controls.status.content


def test_a_refused_decision_shows_why(data_dir):
    def refuse(*_):
        raise ValueError("episode 1 is fitting; only labelled episodes can be reviewed")

    viewer = EpisodeViewer(data_dir, port=0, decide=refuse)
    viewer.start()
    try:
        viewer.show(1, "annotator")
        viewer.controls.accept.value = True
        assert "only labelled episodes can be reviewed" in viewer.controls.status.content
    finally:
        viewer.stop()


def test_unknown_or_unlabelled_episodes_are_refused(viewer, data_dir, tmp_path):
    with pytest.raises(FileNotFoundError, match="episode 99"):
        viewer.show(99, "annotator")
    unlabelled = data_dir / "episodes" / "2"
    shutil.copytree(data_dir / "episodes" / "1", unlabelled)
    (unlabelled / "poses.json").unlink()
    with pytest.raises(FileNotFoundError, match="poses.json"):
        viewer.show(2, "annotator")
    assert viewer.current_episode is None


def test_a_missing_video_still_shows_the_poses(viewer, data_dir):
    moved = data_dir / "episodes" / "3"
    shutil.copytree(data_dir / "episodes" / "1", moved)
    episode = json.loads((moved / "episode.json").read_text())
    (moved / "episode.json").write_text(json.dumps({**episode, "video": str(moved / "gone.mp4")}))
    viewer.show(3, "annotator")
    assert viewer.nodes.frustum.image is None and "No frame image" in viewer.controls.header.content
    assert_geoms_at(viewer, data_dir, 0)


def test_importing_the_module_stays_light():
    code = "import sys, ui.viewer; print(sorted({'viser', 'torch', 'trimesh', 'cv2'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=Path(__file__).resolve().parents[2]).stdout
    assert out.strip() == "[]"


def test_binds_loopback_and_stop_frees_the_port(data_dir):
    viewer = EpisodeViewer(data_dir, port=0)
    viewer.start()
    url = viewer.url
    assert url.startswith("http://127.0.0.1:")
    port = int(url.rsplit(":", 1)[1])
    viewer.stop()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))  # raises if the server still held it


def test_show_before_start_says_so(data_dir):
    with pytest.raises(RuntimeError, match="start"):
        EpisodeViewer(data_dir).show(1, "annotator")


# --- in a real browser ---------------------------------------------------------------------------------------

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--window-size=1280,800"]


@pytest.fixture
def browser(tmp_path):
    webdriver = pytest.importorskip("selenium.webdriver")
    if not (Path("/usr/bin/chromium").exists() and Path("/usr/bin/chromedriver").exists()):
        pytest.skip("chromium/chromedriver missing: run scripts/system-deps.sh --test")
    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in [*CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'chromium-profile'}"]:
        options.add_argument(flag)
    driver = webdriver.Chrome(service=webdriver.ChromeService("/usr/bin/chromedriver"), options=options)
    yield driver
    driver.quit()


def wait_for(predicate, timeout=20.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if result := predicate():
            return result
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.mark.browser
def test_review_in_chromium(viewer, decisions, browser, tmp_path):
    from selenium.webdriver.common.by import By

    browser.get(viewer.url)
    hint = NO_EPISODE.splitlines()[-1]
    wait_for(lambda: hint in browser.find_element(By.TAG_NAME, "body").text, what="the open-an-episode hint")

    viewer.show(1, "annotator")  # the open tab follows: scene, panel and camera are pushed to it
    accept = wait_for(lambda: next(iter(browser.find_elements(By.XPATH, "//button[contains(., 'Accept')]")), None),
                      what="the Accept button")
    assert "Episode 1" in browser.find_element(By.TAG_NAME, "body").text
    time.sleep(3.0)  # SwiftShader: let the meshes and the frame texture render
    shot = tmp_path / "viewer.png"
    browser.save_screenshot(str(shot))

    accept.click()
    wait_for(lambda: decisions, timeout=5.0, what="decide() after the click")
    assert decisions == [(1, "accept", None, "annotator")]
