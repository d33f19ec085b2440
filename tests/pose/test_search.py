"""The local search of tracking: a blade swung far off, where the image does not hold it, folds back;
a wrist turned past the inner grid is reached by its outer ring."""

import json
import math

import cv2
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.pose import search
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.targets import FrameViews, build_targets, frame_intrinsics
from surgvil_label.video import read_frames


@pytest.fixture(scope="module")
def episode(synth_episode):
    # The scissors with a nearly closed jaw (2 deg) at a yaw of 22 deg.
    return synth_episode(instrument="mcs", frames=8, width=960, height=540, seed=21)


def searched_joints(episode, offset_deg: tuple[float, float, float]) -> tuple[torch.Tensor, torch.Tensor]:
    """The search's joints and the truth, the search started from the truth's joints moved by offset (pitch, yaw, jaw)."""
    gt = json.loads((episode / "gt.json").read_text())["frames"][0]
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    view = FrameViews(0, next(iter(read_frames(episode / "video.mp4"))),
                      cv2.imread(str(episode / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1, config.frame_downscale)
    T = torch.tensor(gt["T_camera_shaft"], dtype=torch.float32)
    q_true = torch.tensor([gt["joints"][k] for k in ("pitch", "yaw", "jaw")], dtype=torch.float32)
    q = q_true + torch.tensor([math.radians(d) for d in offset_deg])
    tool = instrument.tool_pose(T[None], q[None]).numpy()
    K = frame_intrinsics(camera, config.frame_downscale)
    coarse, fine = (build_targets([view], tool, camera, K, size, "cpu") for size in (config.crop_size // 2, config.crop_size))
    _, found = search.search_around(instrument, T, q, coarse, fine, config)
    return found, q_true


@pytest.mark.parametrize("swing_deg", [25.0, 35.0])
def test_a_blade_swung_open_folds_back_onto_the_one_seen(episode, swing_deg):
    found, truth = searched_joints(episode, (0.0, swing_deg, 2 * swing_deg))  # one blade kept: yaw - jaw / 2
    assert math.degrees(abs(found[2] - truth[2])) < 8  # jaw
    assert math.degrees(abs(found[1] - truth[1])) < 5  # yaw


def test_without_the_closing_steps_the_grid_cannot_reach_it(episode, monkeypatch):
    monkeypatch.setattr(search, "_closing_steps", lambda q: q.new_zeros(0, 4))
    found, truth = searched_joints(episode, (0.0, 35.0, 70.0))
    assert math.degrees(found[2] - truth[2]) > 30


def test_a_wrist_turned_past_the_inner_grid_is_reached(episode):
    found, truth = searched_joints(episode, (-24.0, 0.0, 0.0))
    assert math.degrees(abs(found[0] - truth[0])) < 5  # pitch


def test_without_the_outer_ring_it_is_not(episode, monkeypatch):
    monkeypatch.setattr(search, "_on_edge", lambda step: False)
    found, truth = searched_joints(episode, (-24.0, 0.0, 0.0))
    assert math.degrees(abs(found[0] - truth[0])) > 8


@pytest.mark.parametrize("name", ["lnd", "mcs"])
def test_a_blade_swing_holds_one_blade_where_it_is(name):
    instrument = load_instrument(name)
    jaw_high = instrument.joint_limits["jaw"][1]
    T, q = torch.eye(4)[None], torch.tensor([0.2, -0.3, 0.6])
    swings = search.blade_swings(q, jaw_high)
    n = len(search.SWING_JAW_FRACTIONS)
    assert torch.allclose(swings[:n, 2], torch.tensor(search.SWING_JAW_FRACTIONS) * jaw_high)
    before = instrument.forward_kinematics(T, q[None]).expand(n, -1, 4, 4)
    for kept, moved, swung in (("blade1", "blade2", swings[:n]), ("blade2", "blade1", swings[n:])):
        after = instrument.forward_kinematics(T.expand(n, 4, 4), swung)
        of = {b: [g for g, geom in enumerate(instrument.geoms) if geom.name.startswith(b)] for b in (kept, moved)}
        assert torch.allclose(after[:, of[kept]], before[:, of[kept]], atol=1e-6)
        assert not torch.allclose(after[:, of[moved]], before[:, of[moved]], atol=1e-4)


def test_each_configuration_is_scored_on_its_own(episode):
    """frame_loss scores alternatives: with the fit's temporal term on, none pays for its neighbours in the list."""
    gt = json.loads((episode / "gt.json").read_text())["frames"][0]
    instrument, camera, config = load_instrument("mcs"), load_camera(episode / "camera.json"), FitConfig()
    assert config.temporal_weight > 0
    view = FrameViews(0, next(iter(read_frames(episode / "video.mp4"))),
                      cv2.imread(str(episode / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1, config.frame_downscale)
    T = torch.tensor(gt["T_camera_shaft"], dtype=torch.float32).expand(4, 4, 4)
    q = torch.tensor([gt["joints"][k] for k in ("pitch", "yaw", "jaw")]) + torch.tensor(
        [[0.0, 0.0, 0.0], [0.0, 0.4, 0.0], [0.0, -0.4, 0.3], [0.3, 0.0, 0.0]])
    targets = build_targets([view], instrument.tool_pose(T[:1], q[:1]).numpy(), camera,
                            frame_intrinsics(camera, config.frame_downscale), config.crop_size, "cpu")
    together = search.frame_loss(instrument, T, q, targets, config)
    alone = torch.cat([search.frame_loss(instrument, T[k : k + 1], q[k : k + 1], targets, config) for k in range(4)])
    torch.testing.assert_close(together, alone, rtol=1e-4, atol=1e-5)
