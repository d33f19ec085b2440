"""The first frame, from its mask alone: hypotheses around the shaft axis, keep the best.

The shaft axis comes in closed form from the mask (`shaft.py`); roll, pitch, yaw and the
jaw cannot be read off it, and its tilt towards the camera only poorly, so a grid of them
is scored by Dice in one batched render, and the best few are refined with the full loss;
at a shot's first frame, so is the best one's half-turn twin (`frames.half_turn_twins`).
Where the whole frame puts the shaft's end elsewhere along the axis, the search runs from
there too.
"""

from __future__ import annotations

import itertools
from dataclasses import fields, replace

import numpy as np
import torch

from surgvil_label.instruments import Instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.frames import half_turn_twins, shaft_frames
from surgvil_label.pose.optimize import Solution, Targets, refine
from surgvil_label.pose.search import PIXELS_PER_RENDER, climb, crop_dice, losses_in_every_crop, repeat_targets, view_dice
from surgvil_label.pose.shaft import ShaftAxis
from surgvil_label.pose.targets import FrameViews, build_targets
from surgvil_label.video import Camera

ROLLS = np.radians(np.arange(0, 360, 15))
WRIST = np.radians([-50.0, -25.0, 0.0, 25.0, 50.0])
JAW_FRACTIONS = (0.05, 0.3, 0.6)
# The shaft axis turned towards or away from the camera (`ShaftAxis.tilted`): from a
# segmenter's mask the axis's tilt is often several degrees off, up to tens of degrees.
TILTS = np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])
WELL_EXPLAINED_IOU = 0.9
# Where another instrument hides the tube's end, the axis's origin is only the nearest the
# shaft origin can be: positions up to 40 mm further along are scored too. Where the end is
# seen, the narrowing can still come late, the wrist's links keeping the mask as wide a
# little past it (development scissors 600103, frame 0: 10 mm, from true masks too), so
# positions up to 20 mm back are scored. The axis's own place comes first: it wins ties.
SHIFTS_AHEAD = np.arange(0.0, 0.0401, 0.004)
SHIFTS_BACK = -np.arange(0.0, 0.0201, 0.004)


def hypotheses(instrument: Instrument, axis: ShaftAxis) -> tuple[np.ndarray, np.ndarray]:
    """T_camera_shaft (N, 4, 4) and joints (N, 3) over the grid of tilt, roll, pitch, yaw and jaw."""
    jaw_high = instrument.joint_limits["jaw"][1]
    grid = list(itertools.product(TILTS, ROLLS, WRIST, WRIST, JAW_FRACTIONS))
    rolls = np.array([g[1] for g in grid])
    joints = np.array([(p, y, f * jaw_high) for _, _, p, y, f in grid])
    tilted = {tilt: axis.tilted(tilt).direction for tilt in TILTS}
    directions = np.array([tilted[g[0]] for g in grid])
    T = shaft_frames(np.tile(axis.origin, (len(grid), 1)), directions, rolls)
    return T, joints


def fit_first_frame(instrument: Instrument, axis: ShaftAxis, view: FrameViews, camera: Camera, frame_K: np.ndarray,
                    config: FitConfig, twin: bool = True) -> Solution:
    """The best pose of one frame over the hypotheses, refined.

    The search is also run from the origin placed along the axis where the whole frame is
    best explained (`_placed_along`): back from the tube's end seen, or on past it where
    another instrument hides it; the pose that explains the frame better is kept.
    `twin`: the best pose's half-turn twin is refined too (`_twin_of_best`), unless the
    instrument looks the same either way.
    """
    twin = twin and not instrument.half_turn_symmetric
    solution = _best(_searched(instrument, axis, view, camera, frame_K, config, twin))
    placed = _placed_along(instrument, axis, view, frame_K, config)
    if not np.array_equal(placed.origin, axis.origin):
        # Each search's crop is placed around its own axis: the two are compared in the same crops.
        other = _best(_searched(instrument, placed, view, camera, frame_K, config, twin))
        mine, theirs = losses_in_every_crop(instrument, [view], (solution, other), camera, frame_K, config)
        solution = other if float(theirs[0]) < float(mine[0]) else solution
    return solution


def _best(solution: Solution) -> Solution:
    k = int(torch.argmin(solution.loss))
    return Solution(*(getattr(solution, f.name)[k : k + 1] for f in fields(Solution)))


def _cat(*solutions: Solution) -> Solution:
    return Solution(*(torch.cat([getattr(s, f.name) for s in solutions]) for f in fields(Solution)))


def _refined_apart(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, targets: Targets, config: FitConfig,
                   iterations: int) -> Solution:
    """`refine` of configurations (N, ...) of one frame's targets, in batches of about PIXELS_PER_RENDER pixels.

    Without the temporal term the configurations do not interact, so the batches give the
    same result as one; 48 hypotheses in the coarse crop took 1.9 s as one batch, 1.2 s as two.
    """
    pixels = targets.crop_mask[0].numel() + targets.frame_mask[0].numel()
    size = -(-len(T) // max(1, round(len(T) * pixels / PIXELS_PER_RENDER)))
    parts = []
    for i in range(0, len(T), size):
        T_part, q_part = T[i : i + size], q[i : i + size]
        parts.append(refine(instrument, T_part, q_part, repeat_targets(targets, len(T_part)), config, iterations))
    return _cat(*parts)


def _searched(instrument: Instrument, axis: ShaftAxis, view: FrameViews, camera: Camera, frame_K: np.ndarray,
              config: FitConfig, twin: bool) -> Solution:
    T, joints = hypotheses(instrument, axis)
    T_t = torch.as_tensor(T, device=config.device, dtype=torch.float32)
    q_t = torch.as_tensor(joints, device=config.device, dtype=torch.float32)
    # One crop for every hypothesis, around the wrist where the axis puts it.
    straight = np.eye(4)
    straight[:3, 2], straight[:3, 3] = axis.direction, axis.origin
    coarse = build_targets([view], straight[None], camera, frame_K, config.crop_size // 2, config.device)
    targets = build_targets([view], straight[None], camera, frame_K, config.crop_size, config.device)
    scores = crop_dice(instrument, T_t, q_t, coarse, config)
    # Coarse Dice barely tells the basins apart: refine many briefly in the coarse crop, then
    # the best few fully.
    first = FitConfig(**{**config.__dict__, "temporal_weight": 0.0})
    best = torch.argsort(scores)[: 6 * config.hypotheses_kept]
    brief = _refined_apart(instrument, T_t[best], q_t[best], coarse, first, config.first_iterations // 4)
    best = torch.argsort(brief.loss)[: config.hypotheses_kept]
    solution = _refined_apart(instrument, brief.T_camera_shaft[best], brief.joints[best], targets, first,
                              config.first_iterations)
    if float(solution.iou.max()) < WELL_EXPLAINED_IOU:
        solution = _climbed(instrument, solution, coarse, targets, first)
    return _cat(solution, _twin_of_best(instrument, solution, targets, first)) if twin else solution


def _twin_of_best(instrument: Instrument, solution: Solution, targets: Targets, config: FitConfig) -> Solution:
    """The best pose's half-turn twin (`frames.half_turn_twins`), refined.

    The grid holds both twins, but coarse Dice cannot tell them apart and the refined
    survivors can all sit in the wrong one (held-out scissors 700101 from a segmenter's
    masks: loss 0.174 as the twin, 0.154 refined from the truth).
    """
    k = int(torch.argmin(solution.loss))
    T, q = half_turn_twins(solution.T_camera_shaft[k : k + 1], solution.joints[k : k + 1])
    return _refined_apart(instrument, T, instrument.clamp_joints(q), targets, config, config.first_iterations)


def _placed_along(instrument: Instrument, axis: ShaftAxis, view: FrameViews, frame_K: np.ndarray,
                  config: FitConfig) -> ShaftAxis:
    """The axis with its origin moved along it to where the whole-frame view is best explained.

    Each position (`SHIFTS_BACK`, or `SHIFTS_AHEAD` where the end is hidden) is scored by
    the best Dice over rolls and jaws (wrist straight). Where the other instrument hides
    every position alike, the axis's own is kept.
    """
    shifts = SHIFTS_BACK if axis.end_seen else SHIFTS_AHEAD
    jaws = np.array(JAW_FRACTIONS) * instrument.joint_limits["jaw"][1]
    grid = list(itertools.product(shifts, ROLLS, jaws))
    origins = np.array([axis.origin + shift * axis.direction for shift, _, _ in grid])
    T = shaft_frames(origins, np.tile(axis.direction, (len(grid), 1)), np.array([g[1] for g in grid]))
    q = np.array([(0.0, 0.0, jaw) for _, _, jaw in grid])

    def tensor(a):
        return torch.as_tensor(a, device=config.device, dtype=torch.float32)

    scores = view_dice(instrument, tensor(T), tensor(q), tensor(frame_K), tensor(view.frame_mask),
                       tensor(view.frame_weight), config)
    best = scores.reshape(len(shifts), -1).min(dim=1).values
    shift = shifts[int(torch.argmin(best))]
    return replace(axis, origin=axis.origin + shift * axis.direction)


def _climbed(instrument, solution: Solution, coarse, targets, config: FitConfig) -> Solution:
    """The survivors moved by a few rounds of local grid search, then refined again.

    Gradient steps stop in the nearest basin; the grid reaches the next ones. Only for a
    first frame whose mask no survivor explains well: where one does, other basins of
    similar loss are more often the wrong twin than a better fit.
    """
    climbed = [climb(instrument, T, q, coarse, targets, config) for T, q in zip(solution.T_camera_shaft, solution.joints)]
    return _refined_apart(instrument, torch.stack([t for t, _ in climbed]), torch.stack([q for _, q in climbed]),
                          targets, config, config.first_iterations // 2)
