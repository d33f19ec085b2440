"""Render-and-compare refinement of a batch of frames with Adam.

Each frame's shaft pose is its starting pose times exp(xi), xi in the shaft frame
(millimetres, radians), so moving along the shaft and rolling about it are single
coordinates. All frames of a window are one batch: one render per view per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from surgvil_label.instruments import Instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.losses import dice_loss, ssim_loss, temporal_loss


@dataclass
class Targets:
    """Observed views of B frames, as tensors on the fit's device."""

    crop_K: torch.Tensor  # (B, 3, 3) intrinsics of each frame's wrist crop
    crop_mask: torch.Tensor  # (B, S, S) observed tool coverage in [0, 1]
    crop_rgb: torch.Tensor  # (B, 3, S, S) observed colour in [0, 1]
    frame_K: torch.Tensor  # (3, 3) intrinsics of the downscaled whole frame
    frame_mask: torch.Tensor  # (B, h, w)
    crop_weight: torch.Tensor  # (B, S, S) 0 where another instrument may hide the tool, else 1
    frame_weight: torch.Tensor  # (B, h, w)


@dataclass
class Solution:
    T_camera_shaft: torch.Tensor  # (B, 4, 4)
    joints: torch.Tensor  # (B, 3)
    loss: torch.Tensor  # (B,) final loss per frame
    dice: torch.Tensor  # (B,) final 1 - Dice, both views summed
    ssim: torch.Tensor  # (B,) final SSIM of the crop
    iou: torch.Tensor  # (B,) IoU of the hard masks, the worse of the two views
    coverage: torch.Tensor  # (B,) observed / rendered tool area in the whole-frame view, hidden parts unobserved
    wrist_seen: torch.Tensor  # (B,) share of the rendered wrist crop's tool the image shows (not hidden, in view)


def refine(instrument: Instrument, T0: torch.Tensor, joints0: torch.Tensor, targets: Targets, config: FitConfig,
           iterations: int, anchors: torch.Tensor | None = None) -> Solution:
    """Adam on the window's poses and joints from (T0 (B, 4, 4), joints0 (B, 3)).

    `anchors` (A, 4, 4): the tool poses of the frames just before the window (already
    fitted and fixed), so the temporal term continues across windows.
    """
    xi = torch.zeros(len(T0), 6, device=T0.device, dtype=T0.dtype, requires_grad=True)
    joints = joints0.clone().requires_grad_(True)
    low, high = _limits(instrument, T0)
    optimizer = torch.optim.Adam([
        {"params": [xi], "lr": 1.0},  # scaled per coordinate below
        {"params": [joints], "lr": config.lr_joints},
    ])
    scale = torch.tensor([config.lr_translation_mm * 1e-3] * 3 + [config.lr_rotation] * 3, device=T0.device, dtype=T0.dtype)
    terms = None
    for step in range(iterations + 1):
        T = T0 @ se3_exp(xi * scale)
        q = torch.maximum(torch.minimum(joints, high), low)
        # The all-pairs pass only now and then, and for the final scores.
        fresh = terms is None or step % config.winners_refresh == 0 or step == iterations
        terms = loss_terms(instrument, T, q, targets, config, anchors, None if fresh else terms)
        if step == iterations:
            break
        if step == 0:  # the frames whose wrist the image hardly shows keep their joints
            held = _wrist_seen(terms) < config.wrist_frozen_below
        optimizer.zero_grad()
        terms["loss"].nan_to_num(nan=0.0).sum().backward()
        joints.grad[held] = 0.0
        for p in (xi, joints):  # a degenerate pixel must not end the fit
            p.grad.nan_to_num_(nan=0.0, posinf=0.0, neginf=0.0)
        optimizer.step()
        for group in optimizer.param_groups:  # cosine decay: large steps first, settle at the end
            group["lr"] = group.setdefault("initial_lr", group["lr"]) * 0.5 * (1 + np.cos(np.pi * (step + 1) / iterations))
    return _solution(T.detach(), q.detach(), terms, targets)


def se3_exp(xi: torch.Tensor) -> torch.Tensor:
    """SE(3) exponential (B, 6) -> (B, 4, 4), translation first, as kornia's `Se3.exp(xi).matrix()`.

    torch's matrix exponential of the twist's 4x4 matrix: the same map to float rounding,
    with forward and backward a fifth of kornia's cost (0.4 against 1.9 ms for a window of
    8 frames here, which was 5 % of every optimiser step).
    """
    v, w = xi[:, :3], xi[:, 3:]
    zero = torch.zeros_like(v[:, 0])
    twist = torch.stack([zero, -w[:, 2], w[:, 1], v[:, 0],
                         w[:, 2], zero, -w[:, 0], v[:, 1],
                         -w[:, 1], w[:, 0], zero, v[:, 2],
                         zero, zero, zero, zero], dim=1)
    return torch.linalg.matrix_exp(twist.reshape(-1, 4, 4))


def _solution(T, q, terms: dict, targets: Targets) -> Solution:
    with torch.no_grad():
        iou = torch.minimum(_iou(terms["crop_seen"], targets.crop_mask), _iou(terms["frame_seen"], targets.frame_mask))
        # Behind another instrument the tool is not observed either: the IoU, taken over the
        # visible pixels only, cannot vouch for what is hidden.
        rendered = (terms["frame"].mask > 0.5).flatten(1).sum(1).clamp(min=1)
        coverage = (targets.frame_mask > 0.5).flatten(1).sum(1) / rendered
    return Solution(T, q, terms["loss"].detach(), terms["dice"].detach(), 1 - terms["ssim"].detach(), iou, coverage,
                    _wrist_seen(terms))


def _wrist_seen(terms: dict) -> torch.Tensor:
    """(B,) the share of the rendered wrist crop's tool the image shows (not hidden, in view)."""
    with torch.no_grad():
        return terms["crop_seen"].flatten(1).sum(1) / terms["crop"].mask.flatten(1).sum(1).clamp(min=1e-6)


def _iou(rendered: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
    a, b = rendered > 0.5, observed > 0.5
    union = (a | b).flatten(1).sum(1)
    return (a & b).flatten(1).sum(1) / union.clamp(min=1)


def loss_terms(instrument, T, q, targets: Targets, config: FitConfig, anchors, previous: dict | None = None) -> dict:
    """The loss and its parts; `previous`: the terms of a nearby configuration, whose renderings' winners are reused."""
    from surgvil_label.render import View, render_views

    size = targets.crop_mask.shape[-1]
    reuse = {} if previous is None else {v: previous[v].winners for v in ("crop", "frame")}
    links, geoms = instrument.posed(T, q)  # once for both views and the temporal term
    crop, frame = render_views(instrument, T, q, [
        View(targets.crop_K, size, size, shade=config.ssim_weight > 0, depth=False, winners=reuse.get("crop")),
        View(targets.frame_K, *targets.frame_mask.shape[-2:], shade=False, depth=False, winners=reuse.get("frame")),
    ], softness=config.softness, band=config.band_px, geom_poses=geoms)
    crop_seen, frame_seen = crop.mask * targets.crop_weight, frame.mask * targets.frame_weight
    dice = dice_loss(crop_seen, targets.crop_mask) + dice_loss(frame_seen, targets.frame_mask)
    loss = config.dice_weight * dice
    ssim = torch.zeros_like(dice)
    if config.ssim_weight > 0:
        alpha = crop_seen[:, None]
        composite = alpha * _match_colour(crop.image, alpha, targets.crop_rgb) + (1 - alpha) * targets.crop_rgb
        ssim = ssim_loss(composite, targets.crop_rgb)
        loss = loss + config.ssim_weight * ssim
    if config.temporal_weight > 0 and len(T) + (0 if anchors is None else len(anchors)) >= 3:
        tool = links[:, instrument.tool_link]
        sequence = tool if anchors is None else torch.cat([anchors, tool])
        temporal = temporal_loss(sequence)[-len(T):]  # the change of motion arriving at each frame
        loss = loss + config.temporal_weight * torch.nn.functional.pad(temporal, (len(T) - len(temporal), 0))
    return {"loss": loss, "dice": dice, "ssim": ssim, "crop": crop, "frame": frame, "crop_seen": crop_seen,
            "frame_seen": frame_seen}


def _match_colour(image: torch.Tensor, alpha: torch.Tensor, observed: torch.Tensor) -> torch.Tensor:
    """The shaded model scaled per channel to the observed tool's mean colour.

    The model's materials are nominal, the video's light, haze and white balance are not:
    matching the mean leaves SSIM to compare structure (edges and shading), not the tint.
    """
    with torch.no_grad():
        weight = alpha * (image.sum(1, keepdim=True) > 0)
        gain = (weight * observed).sum((2, 3)) / (weight * image).sum((2, 3)).clamp(min=1e-6)
    return (image * gain[..., None, None].clamp(0.1, 10.0)).clamp(0.0, 1.0)


def _limits(instrument: Instrument, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    low, high = np.array([instrument.joint_limits[n] for n in ("pitch", "yaw", "jaw")]).T
    return like.new_tensor(low), like.new_tensor(high)
