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
from surgvil_label.pose.optimize import Solution, Targets, loss_terms
from surgvil_label.pose.targets import FrameViews, build_targets
from surgvil_label.video import Camera

# Pixels per render call where many configurations are scored or refined apart. Larger
# calls outgrow the CPU's caches: at 64k pixels the first frame's 9000 hypotheses (32x32
# crops) were scored in 1.9 s, at 256 hypotheses (262k pixels) in 2.6 s, to the same bits.
PIXELS_PER_RENDER = 65536
WRIST_STEPS = np.radians([-24.0, -12.0, 0.0, 12.0, 24.0])
JAW_STEPS = np.radians([-20.0, -10.0, 0.0, 10.0, 20.0])
ROLL_STEPS = np.radians([-12.0, 0.0, 12.0])
GRID = np.array(list(itertools.product(ROLL_STEPS, WRIST_STEPS, WRIST_STEPS, JAW_STEPS)))
# Most frames move less than one step of the grid: its inner part (81 of 375) is scored
# first, the outer ring only where the inner part's best lies on its edge.
INNER_REACH = np.radians([12.0, 12.0, 12.0, 10.0]) + 1e-9
INNER = np.all(np.abs(GRID) <= INNER_REACH, axis=1)
CLOSED_JAW = np.radians(5.0)
RERANKED = 8
SWING_JAW_FRACTIONS = (0.06, 0.25, 0.45, 0.65, 0.8)  # of the jaw's range, for `blade_swings`
STEP_PENALTY = 0.005  # loss per squared radian of step: a 24 deg step costs 0.0009


def crop_dice(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, targets: Targets, config: FitConfig) -> torch.Tensor:
    """1 - Dice in the (single-frame) target crop for every configuration (N, 4, 4), (N, 3)."""
    return view_dice(instrument, T, q, targets.crop_K[0], targets.crop_mask[0], targets.crop_weight[0], config)


def view_dice(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, K: torch.Tensor, mask: torch.Tensor,
              weight: torch.Tensor, config: FitConfig) -> torch.Tensor:
    """1 - Dice of every configuration in one view: intrinsics K (3, 3), observed mask and weight (H, W)."""
    from surgvil_label.pose.losses import dice_loss
    from surgvil_label.render import render

    scores = []
    chunk = max(1, PIXELS_PER_RENDER // mask.numel())
    with torch.no_grad():
        for i in range(0, len(T), chunk):
            rendered = render(instrument, T[i : i + chunk], q[i : i + chunk], K, *mask.shape,
                              softness=config.softness, shade=False, depth=False)
            scores.append(dice_loss(rendered.mask * weight, mask.expand_as(rendered.mask)))
    return torch.cat(scores)


def local_grid(T: torch.Tensor, q: torch.Tensor,
               grid: np.ndarray = GRID) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Configurations around one (T_camera_shaft (4, 4), joints (3,)) and their steps (N, 4):
    roll, pitch, yaw, jaw, radians; the grid's (`grid`, steps (G, 4)), then the two that close the jaw."""
    steps = torch.cat([torch.as_tensor(grid, device=T.device, dtype=T.dtype), _closing_steps(q)])
    return *_stepped(T, q, steps), steps


def _stepped(T: torch.Tensor, q: torch.Tensor, steps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    from surgvil_label.pose.frames import roll_about_shaft

    return T @ roll_about_shaft(steps[:, 0]), q + steps[:, 1:]


def _closing_steps(q: torch.Tensor) -> torch.Tensor:
    """Steps (2, 4) that close the jaw onto either blade, the wrist turned to that blade.

    A blade the image does not show (turned behind the wrist, say) leaves the fit free to
    swing it anywhere, often to a joint limit; tens of degrees away, no grid step brings
    it back, but folding it onto the blade that is seen does.
    """
    jaw = q[2]
    zero = torch.zeros_like(jaw)
    return torch.stack([torch.stack([zero, zero, side * 0.5 * jaw, q.new_tensor(CLOSED_JAW) - jaw]) for side in (1.0, -1.0)])


def blade_swings(q: torch.Tensor, jaw_high: float) -> torch.Tensor:
    """Joints (S, 3) with either blade held where it is and the other swung to another opening.

    Blades sit at yaw +- jaw / 2: moving yaw by half the jaw's change keeps one in place.
    Where the blades' plane is seen edge-on, the silhouette hardly tells the jaw's opening
    from the wrist's yaw, and a mask a pixel too wide between the blades (a segmenter's
    rounded corners) is explained by swinging one blade open along the line of sight
    while the other covers the blades seen.
    """
    jaws = q.new_tensor(SWING_JAW_FRACTIONS) * jaw_high
    half_change = 0.5 * (q[2] - jaws)
    return torch.cat([torch.stack([q[0].expand_as(jaws), q[1] + side * half_change, jaws], dim=1) for side in (1.0, -1.0)])


def search_around(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, coarse: Targets, fine: Targets,
                  config: FitConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """The best configuration among the grid around (T, q), joints within limits.

    Coarse-crop Dice ranks the grid, its inner part first and the outer ring only for a
    fast gesture (the inner best on the inner edge). The silhouette cannot tell a wrist
    turned towards the camera from one turned away, so the best few are ranked again by
    the full loss (Dice and shading SSIM) in the fine crop.
    """
    T_grid, q_grid, steps = local_grid(T, q, GRID[INNER])
    q_grid = instrument.clamp_joints(q_grid)
    scores = _grid_scores(instrument, T_grid, q_grid, steps, coarse, config)
    best = int(torch.argmin(scores))
    if best < INNER.sum() and _on_edge(steps[best]):  # not one of the closing steps
        outer = torch.as_tensor(GRID[~INNER], device=T.device, dtype=T.dtype)
        T_outer, q_outer = _stepped(T, q, outer)
        q_outer = instrument.clamp_joints(q_outer)
        T_grid, q_grid, steps = torch.cat([T_grid, T_outer]), torch.cat([q_grid, q_outer]), torch.cat([steps, outer])
        scores = torch.cat([scores, _grid_scores(instrument, T_outer, q_outer, outer, coarse, config)])
    best = torch.argsort(scores)[:RERANKED]
    loss = frame_loss(instrument, T_grid[best], q_grid[best], fine, config) + _smallest_motion(steps[best])
    k = best[int(torch.argmin(loss))]
    return T_grid[k], q_grid[k]


def _grid_scores(instrument, T, q, steps, coarse: Targets, config: FitConfig) -> torch.Tensor:
    """Coarse-crop 1 - Dice plus the motion penalty of each step."""
    return crop_dice(instrument, T, q, coarse, config) + _smallest_motion(steps)


def _smallest_motion(steps: torch.Tensor) -> torch.Tensor:
    # Where the image cannot tell the steps apart (jaws hidden behind the wrist, say), the
    # smallest motion wins instead of whichever step the grid lists first.
    return STEP_PENALTY * steps.square().sum(1)


def _on_edge(step: torch.Tensor) -> bool:
    """Whether a step of the inner grid reaches its edge in a wrist joint or the jaw (roll has no outer ring)."""
    reach = torch.as_tensor(INNER_REACH[1:], dtype=step.dtype, device=step.device) - 1e-6
    return bool((step[1:].abs() >= reach).any())


def frame_loss(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, targets: Targets, config: FitConfig) -> torch.Tensor:
    """The fit's loss without the temporal term for configurations (N, ...) of one frame's targets.

    The configurations are alternatives, not a sequence: with the temporal term on, each
    from the third on would pay for how far it lies from the two listed before it.
    """
    return image_loss(instrument, T, q, repeat_targets(targets, len(T)), config)


def image_loss(instrument: Instrument, T: torch.Tensor, q: torch.Tensor, targets: Targets, config: FitConfig) -> torch.Tensor:
    """(B,) the fit's loss without the temporal term for configurations (B, ...) of B frames' targets."""
    alone = replace(config, temporal_weight=0.0)
    with torch.no_grad():
        return loss_terms(instrument, T, q, targets, alone, None)["loss"]


def losses_in_every_crop(instrument: Instrument, views: list[FrameViews], solutions: tuple[Solution, ...], camera: Camera,
                         frame_K: np.ndarray, config: FitConfig) -> list[torch.Tensor]:
    """Each solution's (B,) loss for B frames' `views` (no temporal term), summed over the wrist
    crops placed around every one of the solutions.

    A solution's own loss is taken in a crop placed around its own wrist, and a crop turned
    with a wrong wrist can leave out the pixels that tell against it (two-tool development
    600101, frame 36: the truth scores 0.058 in the fit's crop and 0.070 in its own, the
    fit 0.070 in its own and 0.079 in the truth's): solutions are compared in the same crops.
    """
    totals = [torch.zeros(len(views), device=config.device)] * len(solutions)
    for around in solutions:
        tool = instrument.tool_pose(around.T_camera_shaft, around.joints).cpu().numpy()
        targets = build_targets(views, tool, camera, frame_K, config.crop_size, config.device)
        totals = [total + image_loss(instrument, s.T_camera_shaft, s.joints, targets, config)
                  for total, s in zip(totals, solutions)]
    return totals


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
