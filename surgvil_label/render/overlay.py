"""The fitted model's outline drawn over the video: what a reviewer looks at first.

Masks of the fitted configuration come from MuJoCo (the same MJCF the fit used), which
renders a full frame in milliseconds; the torch renderer is for gradients, not for this.
The outline is green where the fit is confident and orange where it is flagged.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.video import Camera, open_video_writer, read_frames, undistorter

CONFIDENT = (40, 220, 90)
FLAGGED = (255, 150, 0)
TIP = (255, 255, 255)


def write_overlay(video: str | Path, start: int, end: int, poses: dict, out: str | Path, device: str = "cpu",
                  progress: Callable[[int, int], None] | None = None) -> None:
    """Writes `out` (H.264 mp4) with frames [start, end) of `video` and the outlines of `poses`."""
    from surgvil_label.instruments import load_instrument
    from surgvil_label.synth.scene import SceneRenderer, sample_instrument_look

    camera = Camera.from_dict(poses["camera"])
    frames = poses["frames"]
    undistort = undistorter(camera)
    width, height = camera.width // 2 * 2, camera.height // 2 * 2  # H.264 needs even sizes
    look = sample_instrument_look(np.random.default_rng(0))  # colours do not matter for a mask
    with SceneRenderer(load_instrument(poses["instrument"]), camera, look) as scene, \
            open_video_writer(out, width, height, poses["fps"]) as writer:
        for k, (rgb, frame) in enumerate(zip(read_frames(video, start, end), frames)):
            _, labels = scene.render(np.array(frame["T_camera_shaft"]), _joints(frame))
            writer.write(draw_outline(undistort(rgb), labels > 0, frame, camera.K)[:height, :width])
            if progress:
                progress(k + 1, len(frames))


def draw_outline(rgb: np.ndarray, mask: np.ndarray, frame: dict, K: np.ndarray) -> np.ndarray:
    """A copy of `rgb` with the mask's contour and the tool tip (a poses.json frame) drawn on it."""
    out = np.ascontiguousarray(rgb.copy())
    colour = FLAGGED if frame.get("flags") else CONFIDENT
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, colour, 2, cv2.LINE_AA)
    tip = np.asarray(frame["tip_camera"], dtype=float)
    if tip[2] > 0:
        u, v = (K @ tip)[:2] / tip[2]
        if 0 <= u < out.shape[1] and 0 <= v < out.shape[0]:
            cv2.circle(out, (int(round(u)), int(round(v))), 4, TIP, 1, cv2.LINE_AA)
    return out


def _joints(frame: dict) -> np.ndarray:
    return np.array([frame["joints"][name] for name in ("pitch", "yaw", "jaw")])
