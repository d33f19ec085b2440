"""The first frame, from its mask alone: hypotheses around the shaft axis, keep the best.

The shaft axis comes in closed form from the mask (`shaft.py`); roll, pitch, yaw and the
jaw cannot be read off it, so a grid of them is scored by Dice in one batched render,
and the best few are refined with the full loss.
"""

from __future__ import annotations

import itertools
from dataclasses import fields, replace

import numpy as np
import torch

from surgvil_label.instruments import Instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.frames import shaft_frames
from surgvil_label.pose.optimize import Solution, evaluate, refine
from surgvil_label.pose.shaft import ShaftAxis
from surgvil_label.pose.targets import FrameViews, build_targets
from surgvil_label.video import Camera

ROLLS = np.radians(np.arange(0, 360, 30))
WRIST = np.radians([-45.0, 0.0, 45.0])
JAW_FRACTIONS = (0.1, 0.6)


def hypotheses(instrument: Instrument, axis: ShaftAxis) -> tuple[np.ndarray, np.ndarray]:
    """T_camera_shaft (N, 4, 4) and joints (N, 3) over the grid of roll, pitch, yaw and jaw."""
    jaw_high = instrument.joint_limits["jaw"][1]
    grid = list(itertools.product(ROLLS, WRIST, WRIST, JAW_FRACTIONS))
    rolls = np.array([g[0] for g in grid])
    joints = np.array([(p, y, f * jaw_high) for _, p, y, f in grid])
    T = shaft_frames(np.tile(axis.origin, (len(grid), 1)), np.tile(axis.direction, (len(grid), 1)), rolls)
    return T, joints


def fit_first_frame(instrument: Instrument, axis: ShaftAxis, view: FrameViews, camera: Camera, frame_K: np.ndarray,
                    config: FitConfig) -> Solution:
    """The best pose of one frame over the hypotheses, refined."""
    T, joints = hypotheses(instrument, axis)
    dtype = torch.float32
    T_t = torch.as_tensor(T, device=config.device, dtype=dtype)
    q_t = torch.as_tensor(joints, device=config.device, dtype=dtype)
    tool = instrument.tool_pose(T_t[:1], q_t[:1]).cpu().numpy()
    # One crop for every hypothesis: centred on the wrist as the axis places it.
    targets = build_targets([view], tool, camera, frame_K, config.crop_size // 2, config.device, dtype)
    coarse = FitConfig(**{**config.__dict__, "ssim_weight": 0.0, "temporal_weight": 0.0})
    scores = []
    for chunk in range(0, len(T), 64):
        part = slice(chunk, chunk + 64)
        n = len(T_t[part])
        expanded = _repeat(targets, n)
        scores.append(evaluate(instrument, T_t[part], q_t[part], expanded, coarse)["dice"])
    best = torch.argsort(torch.cat(scores))[: config.hypotheses_kept]
    full = build_targets([view] * len(best), instrument.tool_pose(T_t[best], q_t[best]).cpu().numpy(), camera, frame_K,
                         config.crop_size, config.device, dtype)
    first = FitConfig(**{**config.__dict__, "temporal_weight": 0.0})
    solution = refine(instrument, T_t[best], q_t[best], full, first, config.first_iterations)
    k = int(torch.argmin(solution.loss))
    return Solution(*(getattr(solution, f.name)[k : k + 1] for f in fields(Solution)))


def _repeat(targets, n):
    return replace(
        targets,
        crop_K=targets.crop_K.expand(n, 3, 3),
        crop_mask=targets.crop_mask.expand(n, *targets.crop_mask.shape[1:]),
        crop_rgb=targets.crop_rgb.expand(n, *targets.crop_rgb.shape[1:]),
        frame_mask=targets.frame_mask.expand(n, *targets.frame_mask.shape[1:]),
    )
