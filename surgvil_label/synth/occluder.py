"""A tissue flap that hides part of the scene at one border of the frame."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, eq=False)
class BorderOccluder:
    """Static foreground tissue: straight colour (H, W, 3) and coverage (H, W), float32."""

    rgb: np.ndarray
    alpha: np.ndarray

    def __post_init__(self):
        ys, xs = np.nonzero(self.alpha > 0)
        box = np.s_[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1] if ys.size else np.s_[0:0, 0:0]
        object.__setattr__(self, "box", box)  # the only pixels a frame needs to touch

    def apply(self, img: np.ndarray, labels: np.ndarray) -> None:
        """Covers `img` (H, W, 3) in place and clears the labels it hides (coverage >= 0.5)."""
        box = self.box
        a = self.alpha[box][:, :, None]
        img[box] = img[box] * (1.0 - a) + self.rgb[box] * a
        labels[box][self.alpha[box] >= 0.5] = 0


SIDES = ("top", "bottom", "left", "right")


def sample_border_occluder(tissue_rgb: np.ndarray, side: str, centre: float, rng: np.random.Generator,
                           max_depth: float = 0.1) -> BorderOccluder:
    """A lobe of tissue entering from `side`, at most `max_depth` of the frame deep.

    `centre` places the lobe along that border, as a fraction of its length.
    `tissue_rgb` (H, W, 3) is the episode's background; the flap shows it mirrored and
    darker, as a closer fold of the same tissue would look.
    """
    h, w = tissue_rgb.shape[:2]
    side = SIDES.index(side)
    along = w if side in (0, 1) else h
    across = h if side in (0, 1) else w
    centre = np.clip(centre + rng.uniform(-0.1, 0.1), 0.0, 1.0) * along
    half_width = rng.uniform(0.15, 0.35) * along
    s = np.arange(along)
    profile = np.clip(1.0 - ((s - centre) / half_width) ** 2, 0.0, None) ** 0.5
    depth = profile * rng.uniform(0.4, 1.0) * max_depth * across
    d = np.arange(across)[:, None]
    alpha = (d < depth[None, :]).astype(np.float32)  # (across, along), border at d = 0
    alpha = {0: alpha, 1: alpha[::-1], 2: alpha.T, 3: alpha.T[:, ::-1]}[side]
    alpha = cv2.GaussianBlur(np.ascontiguousarray(alpha), (0, 0), 1.5)
    shade = rng.uniform(0.45, 0.75)
    rgb = np.ascontiguousarray(tissue_rgb[::-1, ::-1] * shade, dtype=np.float32)
    return BorderOccluder(rgb, alpha)
