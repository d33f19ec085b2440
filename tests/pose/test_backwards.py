"""Windows tracked into a wrong basin (a shot's first ones, or those before a kept fresh search) are fitted again backwards."""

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
from surgvil_label.pose.quality import FrameFit, held_absent
from surgvil_label.pose.search import frame_loss
from surgvil_label.pose.targets import FrameViews, build_targets
from surgvil_label.video import read_frames

WINDOW = FitConfig().window


@pytest.fixture(scope="module")
def episode(synth_episode):
    return synth_episode(instrument="mcs", frames=3 * WINDOW, width=960, height=540, seed=23)


def true_pose(gt: dict, i: int) -> tuple[torch.Tensor, torch.Tensor]:
    frame = gt["frames"][i]
    joints = [frame["joints"][k] for k in ("pitch", "yaw", "jaw")]
    return torch.tensor(frame["T_camera_shaft"], dtype=torch.float32), torch.tensor(joints, dtype=torch.float32)


def tracked_a_quarter_turn_off(episode) -> tuple[dict, list[FrameViews], fit._Tracker]:
    """The episode's ground truth, its views, and a tracker whose last pose is frame 0's truth rolled by 90 deg."""
    gt = json.loads((episode / "gt.json").read_text())
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    masks = [cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) == 1 for path in sorted((episode / "masks").glob("*.png"))]
    views = [FrameViews(i, rgb, mask, config.frame_downscale)
             for i, (rgb, mask) in enumerate(zip(read_frames(episode / "video.mp4"), masks))]
    tracker = fit._Tracker(instrument, camera, config)
    T0, q0 = true_pose(gt, 0)
    tracker.history = [(T0 @ roll_about_shaft(torch.tensor([math.pi / 2]))[0], q0)]
    return gt, views, tracker


def errors_of(fits: list, gt: dict) -> dict:
    frames = [gt["frames"][f.index] for f in fits]
    return pose_errors({"instrument": "mcs", "frames": [f.to_json() for f in fits]}, {**gt, "frames": frames})


@pytest.mark.slow
def test_a_wrong_first_window_is_fitted_again_from_the_windows_after_it(episode, monkeypatch):
    """The first window tracked a quarter turn off, the second right: the sweep goes on
    past the second, which it cannot improve, and mends the first."""
    monkeypatch.setattr(fit, "DRIFT_RATIO", math.inf)  # the forward pass keeps its wrong basin
    assert fit.BACKWARD_WINDOWS == 2
    gt, views, tracker = tracked_a_quarter_turn_off(episode)
    tracker.opening = True  # a shot's start
    first, revised = tracker.fit_window(views[:WINDOW])
    assert revised == []
    assert np.median(errors_of(first, gt)["rotation_deg"]) > 30

    tracker.history = [true_pose(gt, WINDOW - 1)]  # the second window tracked in the right basin
    second, revised = tracker.fit_window(views[WINDOW : 2 * WINDOW])
    assert revised == []
    assert np.median(errors_of(second, gt)["rotation_deg"]) < 15

    third, revised = tracker.fit_window(views[2 * WINDOW :])
    assert [f.index for f in third] == list(range(2 * WINDOW, 3 * WINDOW))
    # The second window is not improved (here none of its frames is revised), the first is:
    # 76 deg off forwards, 0.2 deg backwards.
    mended = [f for f in revised if f.index < WINDOW]
    assert [f.index for f in mended] == list(range(WINDOW))
    assert all(f.index < 2 * WINDOW for f in revised)
    assert np.median(errors_of(mended, gt)["rotation_deg"]) < 15
    assert tracker.opening is False  # swept once per shot


@pytest.mark.slow
def test_the_windows_before_a_kept_fresh_search_are_fitted_again_from_it(episode, monkeypatch):
    """A drift the tracker notices only a window late: the window searched afresh mends the one before it."""
    gt, views, tracker = tracked_a_quarter_turn_off(episode)
    T0, q0 = true_pose(gt, 0)
    targets = build_targets(views[:1], tracker.instrument.tool_pose(T0[None], q0[None]).numpy(), tracker.camera,
                            tracker.frame_K, tracker.config.crop_size, "cpu")
    # What the tracker measured while it was right: the true pose's loss on the first frame.
    tracker.reference_loss = float(frame_loss(tracker.instrument, T0[None], q0[None], targets, tracker.config)[0])
    with monkeypatch.context() as patch:
        patch.setattr(fit, "DRIFT_RATIO", math.inf)  # the drift goes unnoticed in the first window
        drifted, revised = tracker.fit_window(views[:WINDOW])
    assert revised == []
    assert np.median(errors_of(drifted, gt)["rotation_deg"]) > 30

    searched, revised = tracker.fit_window(views[WINDOW : 2 * WINDOW])
    assert np.median(errors_of(searched, gt)["rotation_deg"]) < 15  # the fresh search was kept
    assert [f.index for f in revised] == list(range(WINDOW))
    assert np.median(errors_of(revised, gt)["rotation_deg"]) < 15


def test_refitted_frames_replace_their_earlier_fits_in_place():
    first = [held_absent(_fit(i), i) for i in range(3)]
    frames = []
    fit._record(frames, [None, *first[1:]], [])
    fit._record(frames, [_fit(3)], [_fit(1)])
    assert [f and (f.index, f.flags) for f in frames] == [None, (1, []), (2, ["absent"]), (3, [])]


def _fit(index: int) -> FrameFit:
    return FrameFit(index, np.eye(4), np.eye(4), np.zeros(3), np.zeros(3), {}, 1.0)
