"""The first frame's search, from an axis whose tilt or place along it was read wrong."""

import json

import cv2
import numpy as np
import pytest

from surgvil_label.instruments import load_instrument
from surgvil_label.pose import initial
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.shaft import ShaftAxis, shaft_axis_from_mask
from surgvil_label.pose.targets import FrameViews, frame_intrinsics
from surgvil_label.video import read_frames

TILT_ERROR = np.radians(15.0)


@pytest.fixture(scope="module")
def episode(synth_episode):
    return synth_episode(instrument="lnd", frames=1, width=960, height=540, seed=9)


def first_frame_errors(episode, frame_errors) -> dict:
    """Errors of the first frame's search given the mask's shaft axis tilted 15 deg off."""
    gt = json.loads((episode / "gt.json").read_text())
    instrument, camera, config = load_instrument("lnd"), load_camera(episode / "camera.json"), FitConfig()
    tool = cv2.imread(str(episode / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1
    view = FrameViews(0, next(read_frames(episode / "video.mp4")), tool, config.frame_downscale)
    axis = shaft_axis_from_mask(tool, camera.K).tilted(TILT_ERROR)
    solution = initial.fit_first_frame(instrument, axis, view, camera, frame_intrinsics(camera, config.frame_downscale),
                                       config)
    return frame_errors(instrument, camera, view, solution, config, gt)


@pytest.mark.slow
def test_a_first_frame_read_with_the_wrong_tilt_is_found(episode, frame_errors):
    errors = first_frame_errors(episode, frame_errors)
    assert errors["rotation_deg"][0] < 8
    assert errors["tip_m"][0] < 0.004


@pytest.mark.slow
def test_without_the_tilted_hypotheses_it_is_not(episode, frame_errors, monkeypatch):
    monkeypatch.setattr(initial, "TILTS", np.zeros(1))
    assert first_frame_errors(episode, frame_errors)["rotation_deg"][0] > 8


def test_the_hypotheses_tilt_the_axis_about_its_origin():
    origin, direction = np.array([0.0, 0.01, 0.1]), np.array([0.6, 0.0, 0.8])
    T, joints = initial.hypotheses(load_instrument("lnd"), ShaftAxis(origin, direction, 0.0))
    angles = np.degrees(np.arccos(np.clip(T[:, :3, 2] @ direction, -1, 1)))
    assert set(angles.round(3)) == set(np.degrees(np.abs(initial.TILTS)).round(3))
    assert len(T) == len(joints) == len(initial.TILTS) * len(initial.ROLLS) * len(initial.WRIST) ** 2 * len(initial.JAW_FRACTIONS)
    np.testing.assert_allclose(T[:, :3, 3], np.tile(origin, (len(T), 1)))


def test_a_tube_seen_again_past_an_instrument_across_it_is_placed_along_the_axis(synth_episode, past_line_across_shaft):
    """Another instrument lies across the shaft 30 mm short of its origin; the tube and wrist
    show again beyond it. The mask's axis stops at that instrument (its end not seen); the
    whole frame puts the origin back where the tube really ends."""
    episode = synth_episode(frames=3, width=960, height=540, seed=9, instrument="mcs")
    gt = json.loads((episode / "gt.json").read_text())
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    frame_K = frame_intrinsics(camera, config.frame_downscale)
    for frame in gt["frames"]:
        tool = cv2.imread(str(episode / "masks" / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1
        T = np.array(frame["T_camera_shaft"])
        past = past_line_across_shaft(T, camera.K, tool.shape)
        band = (past > 0) & (past < 40)
        axis = shaft_axis_from_mask(tool & ~band, camera.K, hidden=band)
        assert axis is not None and not axis.end_seen
        assert (axis.origin - T[:3, 3]) @ T[:3, 2] < -0.015  # where the tube disappears
        view = FrameViews(0, np.zeros(tool.shape + (3,), np.uint8), tool & ~band, config.frame_downscale, band)
        placed = initial._placed_along(instrument, axis, view, frame_K, config)
        assert abs((placed.origin - T[:3, 3]) @ T[:3, 2]) < 0.005
        np.testing.assert_allclose(placed.direction, axis.direction)


def test_hypotheses_refined_in_batches_come_out_as_refined_in_one(episode, monkeypatch):
    import torch

    from surgvil_label.pose.optimize import refine
    from surgvil_label.pose.search import repeat_targets
    from surgvil_label.pose.targets import build_targets

    instrument, camera, config = load_instrument("lnd"), load_camera(episode / "camera.json"), FitConfig(temporal_weight=0.0)
    tool = cv2.imread(str(episode / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1
    view = FrameViews(0, next(read_frames(episode / "video.mp4")), tool, config.frame_downscale)
    axis = shaft_axis_from_mask(tool, camera.K)
    T, joints = (torch.as_tensor(a[::400][:10], dtype=torch.float32) for a in initial.hypotheses(instrument, axis))
    straight = np.eye(4)
    straight[:3, 2], straight[:3, 3] = axis.direction, axis.origin
    targets = build_targets([view], straight[None], camera, frame_intrinsics(camera, config.frame_downscale), 32, "cpu")
    monkeypatch.setattr(initial, "PIXELS_PER_RENDER", 3 * (32 * 32 + targets.frame_mask[0].numel()))
    apart = initial._refined_apart(instrument, T, joints, targets, config, 6)  # batches of 4, 4 and 2
    whole = refine(instrument, T, joints, repeat_targets(targets, len(T)), config, 6)
    torch.testing.assert_close(apart.T_camera_shaft, whole.T_camera_shaft, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(apart.loss, whole.loss, rtol=1e-5, atol=1e-6)


# Development scissors whose wrist, in the first frame, keeps the mask at the tube's width
# past its end: the narrowing, and the axis's origin with it, comes 10 mm too far on.
LATE_END_SEED = 600103


@pytest.fixture(scope="module")
def late_end(synth_episode):
    folder = synth_episode(instrument="mcs", frames=60, width=960, height=540, seed=LATE_END_SEED, border_occlusion=None)
    gt = json.loads((folder / "gt.json").read_text())
    instrument, camera, config = load_instrument("mcs"), load_camera(folder / "camera.json"), FitConfig()
    tool = cv2.imread(str(folder / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1
    view = FrameViews(0, next(read_frames(folder / "video.mp4")), tool, config.frame_downscale)
    return gt, instrument, camera, config, view, shaft_axis_from_mask(tool, camera.K)


@pytest.mark.slow
def test_a_tube_end_found_too_far_on_is_placed_back_along_the_axis(late_end):
    gt, instrument, camera, config, view, axis = late_end
    T = np.array(gt["frames"][0]["T_camera_shaft"])
    assert axis.end_seen and (axis.origin - T[:3, 3]) @ T[:3, 2] > 0.008
    placed = initial._placed_along(instrument, axis, view, frame_intrinsics(camera, config.frame_downscale), config)
    assert abs((placed.origin - T[:3, 3]) @ T[:3, 2]) < 0.004
    np.testing.assert_allclose(placed.direction, axis.direction)


def late_end_rotation_error(late_end, frame_errors) -> float:
    gt, instrument, camera, config, view, axis = late_end
    solution = initial.fit_first_frame(instrument, axis, view, camera, frame_intrinsics(camera, config.frame_downscale),
                                       config)
    return float(frame_errors(instrument, camera, view, solution, config, gt)["rotation_deg"][0])


@pytest.mark.slow
def test_the_first_frame_is_found_from_the_place_further_back(late_end, frame_errors, monkeypatch):
    assert late_end_rotation_error(late_end, frame_errors) < 12
    monkeypatch.setattr(initial, "SHIFTS_BACK", np.zeros(1))
    assert late_end_rotation_error(late_end, frame_errors) > 20
