"""Scoring many configurations of one frame at once, and the local search of tracking.

The wrist joints, the roll and the jaw can move by ten degrees or more between frames of
a fast gesture; gradient steps from the last pose then slide into the nearest wrong
basin. A small grid around the prediction, scored by Dice in one batched render of a
coarse wrist crop, puts each frame's start in the right basin before refinement.
"""

from __future__ import annotations

import itertools
from dataclasses import replace

import numpy as np
import torch

from surgvil_label.instruments import Instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.optimize import Targets

CHUNK = 256  # hypotheses per render call, bounds memory
WRIST_STEPS = np.radians([-24.0, -12.0, 0.0, 12.0, 24.0])
JAW_STEPS = np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])
ROLL_STEPS = np.radians([-12.0, 0.0, 12.0])
GRID = np.array(list(itertools.product(ROLL_STEPS, WRIST_STEPS, WRIST_STEPS, JAW_STEPS)))
CLOSED_JAW = np.radians(5.0)
RERANKED = 8
STEP_PENALTY = 0.005  # loss per squared radian of step: a 24 deg step costs 0.0009


def crop_dice(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, targets: Targets, config: FitConfig) -> torch.Tensor:
    """1 - Dice in the (single-frame) target crop for every configuration (N, 4, 4), (N, 3)."""
    from surgvil_label.pose.losses import dice_loss
    from surgvil_label.render import render

    size = targets.crop_mask.shape[-1]
    scores = []
    with torch.no_grad():
        for i in range(0, len(T), CHUNK):
            crop = render(instrument, T[i : i + CHUNK], q[i : i + CHUNK], targets.crop_K[0], size, size,
                          softness=config.softness, shade=False)
            scores.append(dice_loss(crop.mask * targets.crop_weight[:1], targets.crop_mask[:1].expand_as(crop.mask)))
    return torch.cat(scores)


def local_grid(T: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Configurations around one (T_camera_shaft (4, 4), joints (3,)) and their steps (N, 4):
    roll, pitch, yaw, jaw, radians; the grid's, then the two that close the jaw."""
    from surgvil_label.pose.frames import roll_about_shaft

    steps = torch.as_tensor(GRID, device=T.device, dtype=T.dtype)
    steps = torch.cat([steps, _closing_steps(q)])
    T_grid = T @ roll_about_shaft(steps[:, 0])
    return T_grid, q + steps[:, 1:], steps


def _closing_steps(q: torch.Tensor) -> torch.Tensor:
    """Steps (2, 4) that close the jaw onto either blade, the wrist turned to that blade.

    A blade the image does not show (turned behind the wrist, say) leaves the fit free to
    swing it anywhere, often to a joint limit; tens of degrees away, no grid step brings
    it back, but folding it onto the blade that is seen does.
    """
    jaw = q[2]
    zero = torch.zeros_like(jaw)
    return torch.stack([torch.stack([zero, zero, side * 0.5 * jaw, q.new_tensor(CLOSED_JAW) - jaw]) for side in (1.0, -1.0)])


def search_around(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, coarse: Targets, fine: Targets,
                  config: FitConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The best configuration among the grid around (T, q), joints within limits.

    Coarse-crop Dice ranks the grid; the silhouette cannot tell a wrist turned towards the
    camera from one turned away, so the best few are ranked again by the full loss
    (Dice and shading SSIM) in the fine crop.
    """
    T_grid, q_grid, steps = local_grid(T, q)
    q_grid = instrument.clamp_joints(q_grid)
    # Where the image cannot tell the steps apart (jaws hidden behind the wrist, say), the
    # smallest motion wins instead of whichever step the grid lists first.
    smallest_motion = STEP_PENALTY * steps.square().sum(1)
    best = torch.argsort(crop_dice(instrument, T_grid, q_grid, coarse, config) + smallest_motion)[:RERANKED]
    loss = frame_loss(instrument, T_grid[best], q_grid[best], fine, config) + smallest_motion[best]
    k = best[int(torch.argmin(loss))]
    return T_grid[k], q_grid[k]


def frame_loss(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, targets: Targets, config: FitConfig) -> torch.Tensor:
    """The fit's loss without the temporal term for configurations (N, ...) of one frame's targets."""
    from surgvil_label.pose.optimize import loss_terms

    with torch.no_grad():
        return loss_terms(instrument, T, q, repeat_targets(targets, len(T)), config, None)["loss"]


def repeat_targets(targets: Targets, n: int) -> Targets:
    """One frame's targets seen by n configurations."""
    return replace(
        targets,
        crop_K=targets.crop_K[:1].expand(n, 3, 3),
        crop_mask=targets.crop_mask[:1].expand(n, *targets.crop_mask.shape[1:]),
        crop_rgb=targets.crop_rgb[:1].expand(n, *targets.crop_rgb.shape[1:]),
        frame_mask=targets.frame_mask[:1].expand(n, *targets.frame_mask.shape[1:]),
        crop_weight=targets.crop_weight[:1].expand(n, *targets.crop_weight.shape[1:]),
        frame_weight=targets.frame_weight[:1].expand(n, *targets.frame_weight.shape[1:]),
    )


def climb(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, coarse: Targets, fine: Targets, config: FitConfig,
          rounds: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """Repeated local search from (T, q) until the best grid point is the centre itself."""
    for _ in range(rounds):
        T_next, q_next = search_around(instrument, T, q, coarse, fine, config)
        if torch.equal(T_next, T) and torch.equal(q_next, q):
            break
        T, q = T_next, q_next
    return T, q
