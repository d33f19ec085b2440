import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.pose.quality import ABSENT

CLI = [sys.executable, "-m", "surgvil_label.cli"]


def fit(episode, out, *extra, instrument=None):
    gt = json.loads((episode / "gt.json").read_text())
    command = [*CLI, "fit", str(episode / "video.mp4"), "--instrument", instrument or gt["instrument"],
               "--camera", str(episode / "camera.json"), "--masks", str(episode / "masks"), "--out", str(out), *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def fitted(synth_episode, tmp_path_factory):
    episode = synth_episode(instrument="mcs", frames=16, width=960, height=540, seed=8)
    out = tmp_path_factory.mktemp("fit") / "poses.json"
    result = fit(episode, out)
    assert result.returncode == 0, result.stderr
    return episode, json.loads(out.read_text()), result


@pytest.mark.slow
def test_fit_writes_poses_json(fitted):
    episode, poses, result = fitted
    assert "16 frames" in result.stdout
    assert poses["instrument"] == "mcs" and poses["fps"] == 30.0 and len(poses["frames"]) == 16
    frame = poses["frames"][0]
    assert set(frame) >= {"index", "T_camera_tool", "T_camera_shaft", "joints", "tip_camera", "quality", "confidence", "flags"}
    assert set(frame["quality"]) == {"dice", "iou", "ssim", "loss", "wrist_seen"}
    assert all(0.0 <= f["confidence"] <= 1.0 for f in poses["frames"])
    assert isinstance(poses["low_confidence_frames"], list)


@pytest.mark.slow
def test_fit_is_accurate_on_a_synthetic_episode(fitted):
    episode, poses, _ = fitted
    errors = pose_errors(poses, json.loads((episode / "gt.json").read_text()))
    assert np.median(errors["origin_m"]) < 0.005
    assert np.median(errors["tip_m"]) < 0.008
    assert np.median([f["quality"]["iou"] for f in poses["frames"]]) > 0.85
    # Rotation is not bounded here yet: the scissors' half-turn about the jaw bisector
    # differs only in which way the blades curve, and the first frame can land on it
    # (benchmarks/pose_accuracy.py reports the rotation error).


@pytest.mark.slow
def test_frames_without_the_tool_are_flagged_and_do_not_drag_their_neighbours(fitted, tmp_path):
    episode, poses, _ = fitted
    copy = tmp_path / "ep"
    shutil.copytree(episode, copy)
    for i in (5, 6):
        path = copy / "masks" / f"{i:06d}.png"
        cv2.imwrite(str(path), np.zeros_like(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)))
    result = fit(copy, tmp_path / "poses.json")
    assert result.returncode == 0, result.stderr
    gapped = json.loads((tmp_path / "poses.json").read_text())
    for i in (5, 6):
        assert ABSENT in gapped["frames"][i]["flags"] and gapped["frames"][i]["confidence"] == 0.0
    gt = json.loads((episode / "gt.json").read_text())
    kept = [i for i in range(16) if i not in (5, 6)]
    before = pose_errors(poses, gt)["origin_m"][kept]
    after = pose_errors(gapped, gt)["origin_m"][kept]
    assert np.median(after) < np.median(before) + 0.001


def test_bad_inputs_exit_with_a_one_line_reason(synth_episode, tmp_path):
    episode = synth_episode(frames=4, width=320, height=180, seed=1)
    cases = {}
    cases["missing masks"] = (["--masks", str(tmp_path / "none")], "no such folder of masks")
    few = tmp_path / "few"
    shutil.copytree(episode / "masks", few)
    (few / "000003.png").unlink()
    cases["mask count"] = (["--masks", str(few)], "1 of 4 masks missing (first 000003.png)")
    small = tmp_path / "small"
    small.mkdir()
    for i in range(4):
        cv2.imwrite(str(small / f"{i:06d}.png"), np.zeros((90, 160), np.uint8))
    cases["mask size"] = (["--masks", str(small)], "160x90, the video is 320x180")
    (tmp_path / "camera.json").write_text("{not json")
    cases["camera"] = (["--camera", str(tmp_path / "camera.json")], "unreadable camera file")
    cases["range"] = (["--start", "2", "--end", "9"], "outside the video's 4 frames")
    for name, (args, message) in cases.items():
        result = fit(episode, tmp_path / "out.json", *args)
        assert result.returncode == 2, name
        assert message in result.stderr, (name, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1, name
    result = fit(episode, tmp_path / "out.json", instrument="hook")
    assert result.returncode == 2 and "invalid choice: 'hook'" in result.stderr
    assert not (tmp_path / "out.json").exists()


@pytest.mark.slow
def test_calibrate_depth_writes_a_calibration(synth_episode, tmp_path):
    episode = synth_episode(instrument="mcs", frames=16, width=960, height=540, seed=8)
    out = tmp_path / "calibration.json"
    result = subprocess.run([*CLI, "calibrate-depth", "--instrument", "mcs", "--episodes", str(episode), "--out", str(out)],
                            capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stderr
    calibration = json.loads(out.read_text())
    assert calibration["depth_span_m"] < 0.02 and calibration["a"] == 1.0  # one short clip: offset only
    assert abs(calibration["b"]) < 0.005
    assert calibration["rmse_after_m"] <= calibration["rmse_before_m"]
