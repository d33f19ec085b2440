"""The scissors' half-turn twin: a shot's first frame's search tries it, and keeps the one that explains the frame."""

import json

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.labels import TOOL_VALUES, segmenter_note
from surgvil_label.pose import initial
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.frames import half_turn_twins
from surgvil_label.pose.shaft import shaft_axis_from_mask
from surgvil_label.pose.targets import FrameViews, frame_intrinsics
from surgvil_label.segment.infer import segment_video
from surgvil_label.video import read_frames

# Scissors whose first frame, from the segmenter's float32 masks, every refined hypothesis
# fitted as its twin (177 deg off): the twin of the best, refined, explains it better.
# (Its bfloat16 masks differ by a few edge pixels, enough for this frame to escape the trap.)
SEED = 700101


def test_a_half_turn_twin_holds_the_wrist_half_a_turn_about_the_jaw_bisector():
    instrument = load_instrument("mcs")
    generator = torch.Generator().manual_seed(0)
    T = torch.eye(4).repeat(5, 1, 1)
    T[:, :3, 3] = torch.tensor([0.0, 0.0, 0.1])
    q = (torch.rand(5, 3, generator=generator) - 0.5) * torch.tensor([1.6, 1.6, 0.0]) + torch.tensor([0.0, 0.0, 0.6])
    T_twin, q_twin = half_turn_twins(T, q)
    half_turn = torch.diag(torch.tensor([-1.0, -1.0, 1.0, 1.0]))
    torch.testing.assert_close(instrument.tool_pose(T_twin, q_twin), instrument.tool_pose(T, q) @ half_turn,
                               atol=1e-6, rtol=0)
    torch.testing.assert_close(q_twin[:, 2], q[:, 2])


@pytest.fixture(scope="module")
def episode(synth_episode, tmp_path_factory):
    folder = synth_episode(instrument="mcs", frames=60, width=960, height=540, seed=SEED, border_occlusion=None)
    masks = tmp_path_factory.mktemp("predicted") / "masks"
    segment_video(folder / "video.mp4", masks, end=1, precision="float32")
    return folder, masks


def first_frame_rotation_error(episode, frame_errors, twin: bool = True) -> float:
    folder, masks = episode
    gt = json.loads((folder / "gt.json").read_text())
    instrument, camera = load_instrument("mcs"), load_camera(folder / "camera.json")
    config = FitConfig(mask_edge_px=segmenter_note(masks)["tool_edge_px"])
    tool = np.isin(cv2.imread(str(masks / "000000.png"), cv2.IMREAD_GRAYSCALE), TOOL_VALUES)
    view = FrameViews(0, next(read_frames(folder / "video.mp4")), tool, config.frame_downscale,
                      edge_px=config.mask_edge_px)
    axis = shaft_axis_from_mask(tool, camera.K, edge_px=config.mask_edge_px)
    solution = initial.fit_first_frame(instrument, axis, view, camera, frame_intrinsics(camera, config.frame_downscale),
                                       config, twin=twin)
    return float(frame_errors(instrument, camera, view, solution, config, gt)["rotation_deg"][0])


@pytest.mark.slow
def test_the_first_frame_of_a_twin_prone_episode_is_found(episode, frame_errors):
    assert first_frame_rotation_error(episode, frame_errors) < 15


@pytest.mark.slow
def test_without_its_twin_it_is_not(episode, frame_errors):
    assert first_frame_rotation_error(episode, frame_errors, twin=False) > 150
