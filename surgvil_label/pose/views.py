"""What the fit compares: a low-resolution view of the whole frame and a crop on the wrist.

The jaws are a few pixels wide in a downscaled frame, so the wrist is also rendered in a
square crop at higher resolution, its intrinsics adjusted (`render.crop_intrinsics`).
Observed masks and colours are resampled into the same windows once per frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

REACH = 0.016  # metres from the tool origin that the crop must show on each side


@dataclass(frozen=True)
class Window:
    """A square window of the full image: left/top pixel edge and side, in full-image pixels."""

    x0: int
    y0: int
    side: int

    def box(self) -> tuple[float, float, float, float]:
        """(x0, y0, x1, y1) in the continuous coordinates where pixel i spans [i - 0.5, i + 0.5)."""
        return (self.x0 - 0.5, self.y0 - 0.5, self.x0 + self.side - 0.5, self.y0 + self.side - 0.5)

    def sample(self, image: np.ndarray, size: int) -> np.ndarray:
        """The window's content resampled to (size, size, ...) by area averaging; zeros outside the image."""
        h, w = image.shape[:2]
        pad = ((max(-self.y0, 0), max(self.y0 + self.side - h, 0)), (max(-self.x0, 0), max(self.x0 + self.side - w, 0)))
        y0, x0 = max(self.y0, 0), max(self.x0, 0)
        crop = image[y0 : self.y0 + self.side, x0 : self.x0 + self.side]
        crop = np.pad(crop, pad + ((0, 0),) * (image.ndim - 2))
        return cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)


def wrist_window(tool_origin: np.ndarray, tool_z: np.ndarray, K: np.ndarray, min_side: int = 32) -> Window:
    """The square around the wrist and jaws of a tool pose (origin (3,), jaw bisector (3,), camera frame)."""
    centre = tool_origin + 0.5 * REACH * tool_z
    depth = max(float(centre[2]), 0.02)
    u, v = (K @ centre)[:2] / centre[2]
    half = max(K[0, 0] * REACH / depth, min_side / 2)
    return Window(int(round(u - half)), int(round(v - half)), int(round(2 * half)))


def downscale(image: np.ndarray, factor: int) -> np.ndarray:
    """Area-averaged downscale of a (H, W, ...) image by an integer factor."""
    h, w = image.shape[:2]
    return cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)
