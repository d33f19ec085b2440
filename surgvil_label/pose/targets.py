"""Observed views of frames, prepared for the optimiser."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from surgvil_label.pose.optimize import Targets
from surgvil_label.pose.views import downscale, wrist_window
from surgvil_label.video import Camera


class FrameViews:
    """One frame's observations: the tool mask and colours, and their whole-frame view.

    `hidden` (H, W) bool marks pixels of other instruments, which may be in front of the
    tool: the loss ignores them (weight 0), so an instrument crossing in front neither
    pushes the fit off the pixels it covers nor counts as tool.
    """

    def __init__(self, index: int, rgb: np.ndarray, tool: np.ndarray, downscale_factor: int,
                 hidden: np.ndarray | None = None, edge_px: float = 0.0):
        self.index, self.rgb, self.tool, self.hidden = index, rgb, tool, hidden
        self.tool_pixels = int(tool.sum())
        self.coverage = shifted_coverage(tool, edge_px)
        self.visible = np.ones(tool.shape, np.float32) if hidden is None else (~hidden).astype(np.float32)
        h, w = tool.shape
        f = downscale_factor
        self.frame_mask = downscale(self.coverage[: h // f * f, : w // f * f], f)
        self.frame_weight = downscale(self.visible[: h // f * f, : w // f * f], f)


def shifted_coverage(mask: np.ndarray, edge_px: float) -> np.ndarray:
    """(H, W) float32 share of each pixel a binary mask covers once its edge moves `edge_px` inward.

    The edge of a binary mask is taken at its pixels' boundary, half a pixel from the
    centres on either side; each pixel's signed distance to it comes from the distance
    transforms of the mask and of its complement (OpenCV's, exact Euclidean).
    """
    coverage = mask.astype(np.float32)
    if edge_px == 0:
        return coverage
    x, y, w, h = cv2.boundingRect(mask.astype(np.uint8))
    if w == 0:
        return coverage
    # Only pixels within 1.5 px of the edge change (|edge_px| <= 1): the box around the mask will do.
    box = np.s_[max(y - 2, 0) : y + h + 2, max(x - 2, 0) : x + w + 2]
    inside = mask[box].astype(np.uint8)
    signed = np.where(inside > 0, cv2.distanceTransform(inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) - 0.5,
                      0.5 - cv2.distanceTransform(1 - inside, cv2.DIST_L2, cv2.DIST_MASK_PRECISE))
    coverage[box] = np.clip(signed + 0.5 - edge_px, 0.0, 1.0)
    return coverage


def frame_intrinsics(camera: Camera, factor: int) -> np.ndarray:
    """K of the whole frame downscaled by an integer factor (pixel centres stay centred)."""
    from surgvil_label.render import crop_intrinsics

    h, w = camera.height // factor, camera.width // factor
    box = (-0.5, -0.5, w * factor - 0.5, h * factor - 0.5)
    return crop_intrinsics(torch.as_tensor(camera.K), torch.tensor(box, dtype=torch.float64), h, w)[0].numpy()


def build_targets(views: list[FrameViews], T_camera_tool: np.ndarray, camera: Camera, frame_K: np.ndarray,
                  size: int, device: str, dtype=torch.float32) -> Targets:
    """Targets for frames whose wrist crops are placed around the given tool poses (B, 4, 4)."""
    from surgvil_label.render import crop_intrinsics

    windows = [wrist_window(T[:3, 3], T[:3, 2], camera.K) for T in T_camera_tool]
    boxes = torch.tensor([w.box() for w in windows], dtype=torch.float64)
    crop_K = crop_intrinsics(torch.as_tensor(camera.K), boxes, size, size)
    crop_mask = np.stack([w.sample(v.coverage, size) for w, v in zip(windows, views)])
    crop_rgb = np.stack([w.sample(v.rgb, size) for w, v in zip(windows, views)]).astype(np.float32) / 255.0
    crop_weight = np.stack([w.sample(v.visible, size) for w, v in zip(windows, views)])

    def tensor(a):
        return torch.as_tensor(np.ascontiguousarray(a), device=device, dtype=dtype)

    return Targets(
        crop_K=tensor(crop_K.numpy()),
        crop_mask=tensor(crop_mask),
        crop_rgb=tensor(crop_rgb.transpose(0, 3, 1, 2)),
        frame_K=tensor(frame_K),
        frame_mask=tensor(np.stack([v.frame_mask for v in views])),
        crop_weight=tensor(crop_weight),
        frame_weight=tensor(np.stack([v.frame_weight for v in views])),
    )
