"""A tracker that slid into a wrong basin searches afresh and comes back."""

import json
import math

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.pose import fit
from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.frames import roll_about_shaft
from surgvil_label.pose.search import frame_loss
from surgvil_label.pose.targets import FrameViews, build_targets
from surgvil_label.video import read_frames

FRAMES = 8


@pytest.fixture(scope="module")
def episode(synth_episode):
    return synth_episode(instrument="mcs", frames=FRAMES, width=960, height=540, seed=21)


def fitted_from_a_wrong_basin(episode, monkeypatch, drift_ratio: float, wrist_seen_before: float = 1.0) -> dict:
    """Errors of one window fitted by a tracker whose last pose is the truth rolled by 90 deg,
    after a window that showed `wrist_seen_before` of the wrist."""
    monkeypatch.setattr(fit, "DRIFT_RATIO", drift_ratio)
    gt = json.loads((episode / "gt.json").read_text())
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    masks = [cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1 for i in range(FRAMES)]
    views = [FrameViews(i, rgb, mask, config.frame_downscale)
             for i, (rgb, mask) in enumerate(zip(read_frames(episode / "video.mp4"), masks))]
    T_true = torch.tensor([gt["frames"][0]["T_camera_shaft"]], dtype=torch.float32)
    q_true = torch.tensor([[gt["frames"][0]["joints"][k] for k in ("pitch", "yaw", "jaw")]], dtype=torch.float32)
    tracker = fit._Tracker(instrument, camera, config)
    # What the tracker measured while it was right: the true pose's loss on the first frame.
    targets = build_targets(views[:1], instrument.tool_pose(T_true, q_true).numpy(), camera, tracker.frame_K,
                            config.crop_size, "cpu")
    tracker.reference_loss = float(frame_loss(instrument, T_true, q_true, targets, config)[0])
    tracker.history = [(T_true[0] @ roll_about_shaft(torch.tensor([math.pi / 2]))[0], q_true[0])]
    tracker.wrist_seen = wrist_seen_before
    frames, _ = tracker.fit_window(views)
    poses = {"instrument": "mcs", "frames": [f.to_json() for f in frames]}
    return pose_errors(poses, {**gt, "frames": gt["frames"][:FRAMES]})


@pytest.mark.slow
def test_a_drifted_tracker_finds_the_right_basin_again(episode, monkeypatch):
    errors = fitted_from_a_wrong_basin(episode, monkeypatch, fit.DRIFT_RATIO)
    # A fresh fit of this episode: 8 deg and 1.2 mm (median); the wrong basin, 66 deg.
    assert np.median(errors["rotation_deg"]) < 15
    assert np.median(errors["tip_m"]) < 0.004


@pytest.mark.slow
def test_without_the_fresh_search_the_wrong_basin_sticks(episode, monkeypatch):
    errors = fitted_from_a_wrong_basin(episode, monkeypatch, math.inf)
    assert np.median(errors["rotation_deg"]) > 30


@pytest.mark.slow
def test_a_wrist_seen_again_after_an_occlusion_is_searched_afresh(episode, monkeypatch):
    """The pose carried through an occlusion can sit in a wrong basin whose loss does not
    look drifted (no drift test here): the window that shows the wrist again is searched afresh."""
    errors = fitted_from_a_wrong_basin(episode, monkeypatch, math.inf, wrist_seen_before=0.1)
    assert np.median(errors["rotation_deg"]) < 15
    assert np.median(errors["tip_m"]) < 0.004


@pytest.mark.slow
def test_a_drifted_window_whose_wrist_is_hidden_is_not_searched_afresh(episode, monkeypatch):
    """Behind another instrument a fresh search has nothing to go by: the window waits for the wrist."""
    monkeypatch.setattr(fit, "WRIST_HIDDEN", 1.01)  # every window's wrist counts as hidden...
    monkeypatch.setattr(fit, "WRIST_SEEN_AGAIN", math.inf)  # ... and none as seen again
    errors = fitted_from_a_wrong_basin(episode, monkeypatch, fit.DRIFT_RATIO)
    assert np.median(errors["rotation_deg"]) > 30


def test_an_axis_pointing_back_along_the_shaft_is_not_taken_for_it():
    """A shaft does not turn round between frames: a mask's axis pointing the other way took
    the wrong end for the wrist, and neither moves the tracked pose nor seeds a fresh search."""
    from surgvil_label.pose.shaft import ShaftAxis

    T = torch.eye(4)
    T[:3, 2] = torch.tensor([0.6, 0.0, 0.8])
    direction = np.array([0.6, 0.0, 0.8])
    assert fit._along(ShaftAxis(np.zeros(3), direction, 0.0), T)
    assert not fit._along(ShaftAxis(np.zeros(3), -direction, 0.0), T)
    tilt = np.arctan2(0.6, 0.8) + np.radians(40.0)
    turned = np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    assert not fit._along(ShaftAxis(np.zeros(3), turned, 0.0), T)  # 40 deg off: not this shaft's axis


def test_a_candidate_is_judged_by_the_images_around_both_wrists(episode):
    """Whether a window is fitted better again is read off the frames, scored in the crops
    around both solutions' wrists, not off the losses each recorded in a crop of its own."""
    gt = json.loads((episode / "gt.json").read_text())
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    masks = [cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1 for i in range(FRAMES)]
    views = [FrameViews(i, rgb, mask, config.frame_downscale)
             for i, (rgb, mask) in enumerate(zip(read_frames(episode / "video.mp4"), masks))]
    T = torch.tensor([f["T_camera_shaft"] for f in gt["frames"][:FRAMES]], dtype=torch.float32)
    q = torch.tensor([[f["joints"][k] for k in ("pitch", "yaw", "jaw")] for f in gt["frames"][:FRAMES]],
                     dtype=torch.float32)

    def solution(T, recorded_loss: float) -> fit.Solution:
        loss = torch.full((FRAMES,), recorded_loss)
        return fit.Solution(T, q, loss, loss, 1 - loss, 1 - loss, torch.ones(FRAMES), torch.ones(FRAMES))

    tracker = fit._Tracker(instrument, camera, config)
    truth = solution(T, recorded_loss=0.9)  # the losses they recorded say the opposite of the frames
    rolled = solution(T @ roll_about_shaft(torch.full((FRAMES,), math.pi / 2)), recorded_loss=0.0)
    assert tracker._image_loss(rolled) < tracker._image_loss(truth)
    assert tracker._explains_better(views, truth, rolled)
    assert not tracker._explains_better(views, rolled, truth)
    assert not tracker._explains_better(views, truth, truth)



def test_a_drifted_window_is_also_fitted_from_the_pose_held(episode):
    """The pose held, without the grid search: the last fitted pose on each frame's own shaft
    axis, its roll and joints as they were (where a search folds the jaw, this keeps it open)."""
    from surgvil_label.pose.frames import roll_of
    from surgvil_label.pose.shaft import shaft_axis_from_mask

    gt = json.loads((episode / "gt.json").read_text())
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    masks = [cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1 for i in range(FRAMES)]
    views = [FrameViews(i, rgb, mask, config.frame_downscale)
             for i, (rgb, mask) in enumerate(zip(read_frames(episode / "video.mp4"), masks))]
    T0 = torch.tensor(gt["frames"][0]["T_camera_shaft"], dtype=torch.float32)
    q0 = torch.tensor([0.1, -0.2, 0.7])
    tracker = fit._Tracker(instrument, camera, config)
    tracker.history = [(T0, q0)]
    T, q = tracker._held_starts(views)
    assert torch.equal(q, q0.expand(FRAMES, 3))
    rolls = roll_of(T.numpy().astype(float))
    np.testing.assert_allclose(rolls, roll_of(T0[None].numpy().astype(float))[0], atol=1e-5)
    for start, mask in zip(T.numpy(), masks):
        axis = shaft_axis_from_mask(mask, camera.K)
        np.testing.assert_allclose(start[:3, 2], axis.direction, atol=1e-5)
        np.testing.assert_allclose(start[:3, 3], axis.origin, atol=1e-6)
