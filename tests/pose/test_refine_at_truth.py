"""Refinement started at the true pose stays there: the loss's optimum is the truth, not beside it;
and recomputing only the pixels near the silhouette's edge refines as recomputing all of them.

With a soft silhouette edge the Dice optimum sat beside the truth (the blur widens the
thin shaft and jaws), and refinement from the truth walked a degree and more away.
"""

import json
from dataclasses import replace

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.optimize import refine
from surgvil_label.pose.targets import FrameViews, build_targets, frame_intrinsics
from surgvil_label.video import read_frames

FRAMES = 8


@pytest.fixture(scope="module")
def at_truth(synth_episode):
    episode = synth_episode(instrument="lnd", frames=FRAMES, width=960, height=540, seed=2)
    gt = json.loads((episode / "gt.json").read_text())["frames"]
    camera = load_camera(episode / "camera.json")
    masks = [cv2.imread(str(episode / "masks" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1 for i in range(FRAMES)]
    frames = list(read_frames(episode / "video.mp4"))
    T = torch.tensor([f["T_camera_shaft"] for f in gt], dtype=torch.float32)
    q = torch.tensor([[f["joints"][k] for k in ("pitch", "yaw", "jaw")] for f in gt], dtype=torch.float32)
    return load_instrument("lnd"), camera, frames, masks, T, q


def refined_from(at_truth, config: FitConfig, T0: torch.Tensor, q0: torch.Tensor):
    """The episode's frames refined from (T0, q0), their crops placed there."""
    instrument, camera, frames, masks, _, _ = at_truth
    views = [FrameViews(i, rgb, mask, config.frame_downscale) for i, (rgb, mask) in enumerate(zip(frames, masks))]
    targets = build_targets(views, instrument.tool_pose(T0, q0).numpy(), camera,
                            frame_intrinsics(camera, config.frame_downscale), config.crop_size, "cpu")
    return refine(instrument, T0, q0, targets, config, config.iterations)


def moved_from_truth(at_truth, config: FitConfig) -> tuple[float, float]:
    """Mean rotation (deg) and shaft-axis angle (deg) between the truth and refinement started there."""
    T = at_truth[4]
    solution = refined_from(at_truth, config, T, at_truth[5])
    R, R_true = solution.T_camera_shaft[:, :3, :3].numpy(), T[:, :3, :3].numpy()
    cos = (np.einsum("nij,nij->n", R, R_true) - 1) / 2
    axis = np.einsum("ni,ni->n", R[:, :, 2], R_true[:, :, 2])
    return float(np.degrees(np.arccos(np.clip(cos, -1, 1))).mean()), float(np.degrees(np.arccos(np.clip(axis, -1, 1))).mean())


@pytest.mark.slow
def test_refinement_from_the_truth_stays_near_it(at_truth):
    rotation, axis = moved_from_truth(at_truth, replace(FitConfig(), temporal_weight=0.0))
    assert rotation < 1.0 and axis < 0.5, (rotation, axis)  # measured 0.52 and 0.26 deg


@pytest.mark.slow
def test_a_soft_edge_walks_away_from_it(at_truth):
    rotation, axis = moved_from_truth(at_truth, replace(FitConfig(), temporal_weight=0.0, softness=0.7))
    assert rotation > 1.5 and axis > 1.0, (rotation, axis)  # measured 2.79 and 1.85 deg


def refined_from_beside_truth(at_truth, config: FitConfig):
    """Refinement started 4.6 deg of roll, 1.5 mm and 0.1 rad of each joint off the truth."""
    from surgvil_label.pose.frames import roll_about_shaft

    T, q = at_truth[4], at_truth[5]
    start = T @ roll_about_shaft(torch.full((len(T),), 0.08))
    start[:, :3, 3] += 0.0015
    return refined_from(at_truth, config, start, q + 0.1)


def rotation_between(a: torch.Tensor, b: torch.Tensor) -> np.ndarray:
    cos = (np.einsum("nij,nij->n", a[:, :3, :3].numpy(), b[:, :3, :3].numpy()) - 1) / 2
    return np.degrees(np.arccos(np.clip(cos, -1, 1)))


@pytest.mark.slow
def test_recomputing_only_the_edge_band_fits_as_recomputing_every_pixel(at_truth):
    every_pixel = refined_from_beside_truth(at_truth, replace(FitConfig(), band_px=1e9))
    band = refined_from_beside_truth(at_truth, FitConfig())
    # Measured: the same poses and joints (0.04 deg is the float32 arccos of identical rotations).
    assert rotation_between(band.T_camera_shaft, every_pixel.T_camera_shaft).max() < 0.1
    assert (band.T_camera_shaft[:, :3, 3] - every_pixel.T_camera_shaft[:, :3, 3]).abs().max() < 2e-5
    assert (band.joints - every_pixel.joints).abs().max() < 2e-3
    # Control: a band narrower than the soft edge leaves out pixels that count.
    narrow = refined_from_beside_truth(at_truth, replace(FitConfig(), band_px=0.5))
    assert rotation_between(narrow.T_camera_shaft, every_pixel.T_camera_shaft).max() > 0.3  # measured 0.79 deg
