"""A tracker that swung one blade open along the line of sight, to cover a segmenter's
rounded corners, swings it back."""

import json
import math

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.labels import TOOL_VALUES, segmenter_note
from surgvil_label.pose import fit
from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.targets import FrameViews
from surgvil_label.segment.infer import segment_video
from surgvil_label.video import read_frames

# Development episode 600104: the scissors' blades seen nearly edge-on. Tracked from the
# segmenter's masks, frames 8-59 were fitted with one blade swung 40-60 deg open and the
# wrist's yaw 20 deg off (median rotation 17.8 deg; 2.6 deg from true masks).
SEED, FIRST, LAST = 600104, 8, 16


@pytest.fixture(scope="module")
def episode(synth_episode, tmp_path_factory):
    folder = synth_episode(instrument="mcs", frames=60, width=960, height=540, seed=SEED, border_occlusion=None)
    masks = tmp_path_factory.mktemp("predicted") / "masks"
    segment_video(folder / "video.mp4", masks, end=LAST)
    return folder, masks


def fitted_from_a_swung_blade(episode, monkeypatch, margin: float) -> dict:
    """Errors of frames 8-15 fitted by a tracker whose last pose (frame 7) is the truth with
    blade 1 held and the jaw opened to 60 deg."""
    folder, masks = episode
    monkeypatch.setattr(fit, "SWING_MARGIN", margin)
    gt = json.loads((folder / "gt.json").read_text())
    instrument, camera = load_instrument("mcs"), load_camera(folder / "camera.json")
    config = FitConfig(mask_edge_px=segmenter_note(masks)["tool_edge_px"], follow_axis_tilt=False)
    views = []
    for i, rgb in enumerate(read_frames(folder / "video.mp4", FIRST, LAST), start=FIRST):
        tool = np.isin(cv2.imread(str(masks / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE), TOOL_VALUES)
        views.append(FrameViews(i, rgb, tool, config.frame_downscale, edge_px=config.mask_edge_px))
    last = gt["frames"][FIRST - 1]
    pitch, yaw, jaw = (last["joints"][k] for k in ("pitch", "yaw", "jaw"))
    swung = math.radians(60.0)
    tracker = fit._Tracker(instrument, camera, config)
    tracker.history = [(torch.tensor(last["T_camera_shaft"], dtype=torch.float32),
                        torch.tensor([pitch, yaw + (jaw - swung) / 2, swung], dtype=torch.float32))]
    frames, _ = tracker.fit_window(views)
    poses = {"instrument": "mcs", "frames": [f.to_json() for f in frames]}
    return pose_errors(poses, {**gt, "frames": gt["frames"][FIRST:LAST]})


@pytest.mark.slow
def test_a_blade_swung_open_along_the_line_of_sight_swings_back(episode, monkeypatch):
    errors = fitted_from_a_swung_blade(episode, monkeypatch, fit.SWING_MARGIN)
    assert np.median(errors["rotation_deg"]) < 8
    assert np.median(errors["jaw_deg"]) < 12


@pytest.mark.slow
def test_without_the_swing_the_blade_stays_open(episode, monkeypatch):
    errors = fitted_from_a_swung_blade(episode, monkeypatch, 1.0)  # no swing explains a frame by more than all of its loss
    assert np.median(errors["rotation_deg"]) > 12


def test_a_swing_that_only_takes_its_blade_out_of_sight_is_not_counted():
    # Two-tool 600103, frame 28: the fit's 23 deg scored 0.04335; swinging the first blade to
    # 36, 52 and 64 deg put it behind the other instrument, where all three score alike.
    losses = torch.tensor([0.1634599, 0.0605862, 0.0432673, 0.0432656, 0.0432653,
                           0.3718621, 0.1771242, 0.3937326, 0.3974780, 0.4054680])
    seen = fit._seen(losses)
    assert torch.isinf(seen[2:5]).all()
    assert torch.equal(seen[[0, 1, 5, 6, 7, 8, 9]], losses[[0, 1, 5, 6, 7, 8, 9]])
    assert float(seen.min()) > 0.04335  # no swing left beats the fit
