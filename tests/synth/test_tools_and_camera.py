import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from surgvil_label.instruments import available_instruments, load_instrument
from surgvil_label.synth import SynthConfig
from surgvil_label.synth.camera_path import MOVED_DEG
from surgvil_label.synth.scene import SceneRenderer, sample_instrument_look
from surgvil_label.video import Camera, read_frames


def load(episode: Path):
    gt = json.loads((episode / "gt.json").read_text())
    n = len(gt["frames"])
    masks = [cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) for i in range(n)]
    instances = [cv2.imread(str(episode / "instances" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED) for i in range(n)]
    return gt, Camera.load(episode / "camera.json"), masks, instances


def joints(frame) -> np.ndarray:
    return np.array([frame["joints"][k] for k in ("pitch", "yaw", "jaw")])


def footprints(gt, camera: Camera) -> np.ndarray:
    """(tools, frames, H, W) bool: where each tool would be seen if it were alone."""
    out = []
    for tool in gt["tools"]:
        look = sample_instrument_look(np.random.default_rng(0))
        with SceneRenderer(load_instrument(tool["instrument"]), camera, look) as scene:
            out.append([scene.render(np.array(f["T_camera_shaft"]), joints(f))[1] == 1 for f in tool["frames"]])
    return np.array(out)


@pytest.mark.parametrize("tools", [2, 3])
def test_instances_carry_one_id_per_tool_and_agree_with_the_class_mask(synth_episode, tools):
    gt, camera, masks, instances = load(synth_episode(tools=tools, seed=3))
    assert len(gt["tools"]) == tools and gt["tools"][0]["instrument"] == gt["instrument"] == "lnd"
    assert {t["instrument"] for t in gt["tools"]} <= set(available_instruments())
    assert all(len(t["frames"]) == 24 for t in gt["tools"])
    for mask, instance in zip(masks, instances):
        assert instance.dtype == np.uint8 and instance.shape == (180, 320)
        assert set(np.unique(instance)) <= set(range(tools + 1))
        np.testing.assert_array_equal(instance > 0, mask == 1)
    seen = [sum(int((m == k).any()) for m in instances) for k in range(1, tools + 1)]
    assert min(seen) >= 12  # every tool is in view for at least half the clip


@pytest.mark.parametrize("tools", [2, 3])
def test_tools_cross_and_the_front_one_hides_the_other(synth_episode, tools):
    gt, camera, _, instances = load(synth_episode(tools=tools, seed=3))
    alone = footprints(gt, camera)
    instances = np.array(instances)
    crossings = 0
    for k in range(tools):
        visible = instances == k + 1
        assert not (visible & ~alone[k]).any()  # a tool is only ever seen where it is
        hidden = alone[k] & ~visible
        per_frame = hidden.sum(axis=(1, 2))
        for i in np.nonzero(per_frame > 30)[0]:
            # What hides it is another instrument, in front of it there.
            in_front = instances[i][hidden[i]]
            assert np.mean(in_front > 0) > 0.95 and not (in_front == k + 1).any()
            crossings += 1
    assert crossings >= 2


def test_primary_tool_keeps_the_single_tool_ground_truth(synth_episode):
    single, _, single_masks, single_instances = load(synth_episode(seed=4))
    several, _, _, _ = load(synth_episode(tools=2, seed=4))
    assert several["tools"][0]["frames"] == single["frames"] == several["frames"]
    assert single["tools"] == [{"instrument": "lnd", "frames": single["frames"]}]
    for mask, instance in zip(single_masks, single_instances):
        np.testing.assert_array_equal(instance, (mask == 1).astype(np.uint8))
    still = np.eye(3).tolist()
    assert all(not c["moved"] and not c["cut"] and c["R_camera_world"] == still for c in single["camera_motion"])


def test_camera_rotations_are_recorded_and_the_tip_follows_them(synth_episode):
    gt, camera, masks, instances = load(synth_episode(camera_motion="pan", seed=6, tools=2))
    motion = gt["camera_motion"]
    R = np.array([c["R_camera_world"] for c in motion])
    np.testing.assert_allclose(R[0], np.eye(3))
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    steps = [math.degrees(math.acos(np.clip((np.trace(b @ a.T) - 1) / 2, -1, 1))) for a, b in zip(R[:-1], R[1:])]
    assert [c["moved"] for c in motion] == [False] + [s > MOVED_DEG for s in steps]
    assert 2 <= sum(c["moved"] for c in motion) < 24
    checked = 0
    for frame, mask in zip(gt["frames"], masks):
        u, v = camera.project(np.array([frame["tip_camera"]]))[0]
        if not (5 < u < camera.width - 5 and 5 < v < camera.height - 5):
            continue
        ys, xs = np.nonzero(mask == 1)  # any tool: the other one may pass in front of the tip
        gap = camera.fx * 0.0155 * math.sin(frame["joints"]["jaw"] / 2) / frame["tip_camera"][2]
        assert np.min(np.hypot(xs - u, ys - v)) <= 1.0 + gap
        checked += 1
    assert checked >= 20
    # Rendered alone from its camera-frame ground truth by a still camera, each tool
    # covers exactly its pixels in the turned camera's frames, less those another hides.
    alone = footprints(gt, camera)
    instances = np.array(instances)
    for k in range(2):
        visible = instances == k + 1
        assert not (visible & ~alone[k]).any()
        assert (instances[alone[k] & ~visible] > 0).all()
        assert visible.sum() > 2000


def test_background_moves_by_the_recorded_homography(synth_episode):
    episode = synth_episode(camera_motion="pan", seed=6, tools=2)
    gt, camera, masks, _ = load(episode)
    frames = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.float32) for f in read_frames(episode / "video.mp4")]
    R = np.array([c["R_camera_world"] for c in gt["camera_motion"]])
    K = camera.K
    for i in (i for i, c in enumerate(gt["camera_motion"]) if c["moved"]):
        H = K @ R[i] @ R[i - 1].T @ np.linalg.inv(K)  # previous view -> this view
        warped = cv2.warpPerspective(frames[i - 1], H, (camera.width, camera.height))
        keep = (cv2.dilate((masks[i] > 0) | (masks[i - 1] > 0), np.ones((9, 9))) == 0).astype(np.uint8)
        keep = cv2.erode(keep, np.ones((25, 25))) > 0  # away from the borders the warp leaves empty
        error_warped = np.abs(warped - frames[i])[keep].mean()
        error_still = np.abs(frames[i - 1] - frames[i])[keep].mean()
        assert error_warped < 0.6 * error_still


def test_a_cut_changes_background_and_placement_and_is_marked(synth_episode):
    gt, camera, _, _ = load(synth_episode(cut_at=12, seed=8, tools=2))
    assert [c["frame"] for c in gt["camera_motion"] if c["cut"]] == [12]
    tips = np.array([f["tip_px"] for f in gt["frames"]])
    jumps = np.linalg.norm(np.diff(tips, axis=0), axis=1)
    assert np.argmax(jumps) == 11 and jumps[11] > 3 * np.delete(jumps, 11).max()
    assert gt["synthetic"]["cut_at"] == 12


def test_bad_tool_and_camera_options_are_refused_with_the_reason():
    with pytest.raises(ValueError, match="tools must be 1 to 3"):
        SynthConfig(tools=4)
    with pytest.raises(ValueError, match="camera motion must be one of none, pan, shake"):
        SynthConfig(camera_motion="zoom")
    with pytest.raises(ValueError, match=r"cut_at must be a frame in \[1, 9\]"):
        SynthConfig(frames=10, cut_at=10)
