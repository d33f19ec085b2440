"""Another instrument in front of the target's distal part: the fit keeps its place along the shaft."""

import json

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.pose import fit
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.targets import FrameViews
from surgvil_label.video import read_frames

FRAMES = 8
HIDDEN_FROM = 0.02  # metres proximal of the shaft origin: everything distal of it is covered


@pytest.fixture(scope="module")
def episode(synth_episode):
    return synth_episode(instrument="mcs", frames=FRAMES, width=960, height=540, seed=22)


def covered(tool: np.ndarray, T: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixels distal of the image line across the shaft HIDDEN_FROM short of its origin."""
    start, end = (K @ (T[:3, 3] - s * T[:3, 2]) for s in (HIDDEN_FROM, 0.0))
    start, end = start[:2] / start[2], end[:2] / end[2]
    distal = (end - start) / np.linalg.norm(end - start)
    ys, xs = np.mgrid[: tool.shape[0], : tool.shape[1]]
    return (xs - start[0]) * distal[0] + (ys - start[1]) * distal[1] > 0


def tracked(episode, tell_hidden: bool, config: FitConfig = FitConfig()) -> tuple[list, np.ndarray, np.ndarray]:
    """One window tracked from the first frame's true pose: its FrameFits, |origin error along the
    shaft| (m) per frame, and how far the shaft truly slid along itself since the first frame
    (what the covered view cannot show)."""
    gt = json.loads((episode / "gt.json").read_text())["frames"]
    instrument, camera = load_instrument("mcs"), load_camera(episode / "camera.json")
    views = []
    for i, rgb in enumerate(read_frames(episode / "video.mp4")):
        tool = cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1
        hidden = covered(tool, np.array(gt[i]["T_camera_shaft"]), camera.K)
        views.append(FrameViews(i, rgb, tool & ~hidden, config.frame_downscale, hidden if tell_hidden else None))
    tracker = fit._Tracker(instrument, camera, config)
    T0 = torch.tensor(gt[0]["T_camera_shaft"], dtype=torch.float32)
    tracker.history = [(T0, torch.tensor([gt[0]["joints"][k] for k in ("pitch", "yaw", "jaw")]))]
    frames, _ = tracker.fit_window(views)
    T_fit = np.array([f.T_camera_shaft for f in frames])
    T_true = np.array([g["T_camera_shaft"] for g in gt[:FRAMES]])
    along = np.abs(np.einsum("ni,ni->n", T_fit[:, :3, 3] - T_true[:, :3, 3], T_true[:, :3, 2]))
    slid = np.abs(np.einsum("ni,ni->n", T_true[:, :3, 3] - T_true[:1, :3, 3], T_true[:, :3, 2]))
    return frames, along, slid


@pytest.mark.slow
def test_a_hidden_wrist_keeps_the_tracked_place_along_the_shaft(episode):
    # The place is held, so the error is at most about the slide since the first frame (1.4 mm
    # per frame here). Measured: 2.8 mm median error for a 5.0 mm median slide.
    frames, along, slid = tracked(episode, tell_hidden=True)
    assert np.median(along) < np.median(slid) + 0.003
    # With the wrist out of sight, roll and jaws are guesses: the frames say so.
    assert all(f.confidence < 0.1 and "low_confidence" in f.flags for f in frames)
    assert all(f.quality["wrist_seen"] < 0.1 for f in frames)


@pytest.mark.slow
def test_a_hidden_wrist_keeps_the_joints_it_was_last_seen_with(episode):
    gt = json.loads((episode / "gt.json").read_text())["frames"]
    last_seen = np.array([gt[0]["joints"][k] for k in ("pitch", "yaw", "jaw")])

    def joints_moved_deg(config: FitConfig) -> np.ndarray:
        frames, _, _ = tracked(episode, tell_hidden=True, config=config)
        fitted = np.array([f.joints for f in frames])
        return np.degrees(np.abs(fitted - last_seen)).max(1)

    assert joints_moved_deg(FitConfig()).max() < 1e-3
    # Left free, the optimiser walks them where nothing is seen (measured: 0.5-0.65 deg in 64 steps).
    assert joints_moved_deg(FitConfig(wrist_frozen_below=0.0)).min() > 0.3


@pytest.mark.slow
def test_taken_for_the_tube_end_the_occluders_edge_pulls_the_shaft_short(episode):
    frames, along, _ = tracked(episode, tell_hidden=False)
    assert np.median(along) > 0.015  # measured: 20 mm, at a confidence of 0.7-1.0
    assert all(f.quality["wrist_seen"] == 1.0 for f in frames)  # nothing known to be hidden
