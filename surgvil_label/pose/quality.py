"""Per-frame results with quality, confidence and flags a reviewer can act on."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from surgvil_label.instruments import JOINT_NAMES, Instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.video import Camera

ABSENT, OCCLUDED, OUT_OF_VIEW, LOW_CONFIDENCE = "absent", "occluded", "out_of_view", "low_confidence"


@dataclass
class FrameFit:
    """One frame's fitted pose (camera frame, metres, radians) and how far to trust it."""

    index: int
    T_camera_shaft: np.ndarray  # (4, 4)
    T_camera_tool: np.ndarray  # (4, 4)
    joints: np.ndarray  # (3,) pitch, yaw, jaw
    tip_camera: np.ndarray  # (3,)
    quality: dict  # dice, iou, ssim, loss of the final fit
    confidence: float  # in [0, 1]
    flags: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "index": self.index,
            "T_camera_tool": self.T_camera_tool.tolist(),
            "T_camera_shaft": self.T_camera_shaft.tolist(),
            "joints": dict(zip(JOINT_NAMES, self.joints.tolist())),
            "tip_camera": self.tip_camera.tolist(),
            "quality": self.quality,
            "confidence": self.confidence,
            "flags": self.flags,
        }


def held_absent(fit: FrameFit, index: int) -> FrameFit:
    """Frame `index`, where the tool is absent: it holds `fit`'s pose with no confidence."""
    return replace(fit, index=index, quality=dict.fromkeys(fit.quality), confidence=0.0, flags=[ABSENT])


def confidence_from_iou(iou: float) -> float:
    """Maps mask agreement to [0, 1]: IoU 0.5 or less is no confidence, 0.9 or more is full."""
    return float(np.clip((iou - 0.5) / 0.4, 0.0, 1.0))


def frame_fits(instrument: Instrument, camera: Camera, views, present, solution, config: FitConfig) -> list[FrameFit]:
    """FrameFits for all `views`; frames not in `present` hold the nearest fitted pose, flagged absent."""
    fitted = {}
    if solution is not None:
        T_tool = instrument.tool_pose(solution.T_camera_shaft, solution.joints)
        tips = instrument.tip_camera(solution.T_camera_shaft, solution.joints)
        for k, view in enumerate(present):
            fitted[view.index] = _fit(k, view.index, solution, T_tool, tips, camera, config)
    out, last = [], None
    for view in views:
        if view.index in fitted:
            last = fitted[view.index]
            out.append(last)
        elif last is not None or fitted:
            out.append(held_absent(last or next(iter(fitted.values())), view.index))
        else:
            out.append(None)  # nothing fitted yet: filled in by the episode
    return out


def _fit(k, index, solution, T_tool, tips, camera: Camera, config: FitConfig) -> FrameFit:
    iou = float(solution.iou[k])
    # Roll, wrist and jaws are read off the wrist: the share of it behind another instrument
    # or past the frame's edge is a share the fit could not see.
    confidence = confidence_from_iou(iou) * float(solution.wrist_seen[k])
    flags = []
    if float(solution.coverage[k]) < 0.6:
        flags.append(OCCLUDED)
    tip = tips[k].cpu().numpy().astype(float)
    u, v = camera.project(tip[None])[0] if tip[2] > 0 else (-1.0, -1.0)
    if not (0 <= u < camera.width and 0 <= v < camera.height):
        flags.append(OUT_OF_VIEW)
    if confidence < config.low_confidence:
        flags.append(LOW_CONFIDENCE)
    quality = {
        "dice": round(1.0 - float(solution.dice[k]) / 2, 5),
        "iou": round(iou, 5),
        "ssim": round(float(solution.ssim[k]), 5),
        "loss": round(float(solution.loss[k]), 6),
        "wrist_seen": round(float(solution.wrist_seen[k]), 4),
    }
    as_np = lambda t: t.detach().cpu().numpy().astype(float)  # noqa: E731
    return FrameFit(index, as_np(solution.T_camera_shaft[k]), as_np(T_tool[k]), as_np(solution.joints[k]), tip,
                    quality, round(confidence, 4), flags)
