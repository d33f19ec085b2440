"""Settings of the pose fit (light: no torch import)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class FitConfig:
    """Loss weights (the paper's defaults), schedule and views of the render-and-compare fit.

    Translations are optimised in millimetres and rotations in radians, so the learning
    rates are steps in those units.
    """

    ssim_weight: float = 0.5
    dice_weight: float = 1.0
    temporal_weight: float = 0.05
    # A frame whose rendered wrist the image shows less of than this share (another
    # instrument in front, the frame's edge) keeps its starting joints through refinement:
    # there the loss hardly changes with them, and Adam, whose steps do not shrink with the
    # gradient, walks them a step a time into poses the image never showed (two-tool
    # 600103, frames 33-39: the jaw 20 -> 10 deg and a blade tip's last pixels lost). Chosen there:
    # 600103's median rotation 5.42 deg with 0.1, 4.05 with 0.15, 4.76 with 0.2.
    wrist_frozen_below: float = 0.15
    window: int = 8  # frames optimised together, coupled by the temporal term
    iterations: int = 64  # Adam steps per window
    first_iterations: int = 60  # for the hypotheses kept on the first frame
    hypotheses_kept: int = 8  # refined fully; six times as many briefly
    crop_size: int = 64  # rendered wrist crop, pixels
    frame_downscale: int = 16  # the whole-frame view, 1/16 of the video's size
    # Soft silhouette edge, rendered pixels. Sharp: with 0.7 the Dice optimum itself sat a
    # degree off the true shaft axis (the soft edge blurs the thin shaft and jaws), and the
    # median rotation error was 2.9 deg on development episodes against 1.1 with 0.25;
    # 0.15 narrows the basins too far (1.9).
    softness: float = 0.25
    # Only pixels this near the silhouette's edge (rendered pixels) are recomputed with
    # gradient: farther ones are saturated (beyond 3 pixels at softness 0.25), and the rest
    # is margin for the steps taken between full renders. With 12 the development episodes
    # were fitted exactly as with every pixel recomputed; with 6 one of them took another
    # path (median rotation 1.00 -> 2.07 deg).
    band_px: float = 12.0
    lr_translation_mm: float = 0.4
    lr_rotation: float = 0.01
    lr_joints: float = 0.03
    winners_refresh: int = 4  # Adam steps between full renders; the others reuse each pixel's nearest geom
    # How far the observed masks' edges sit outside the tool's, video pixels: the fit compares
    # its renders with the masks shifted inward by this much (negative: outward). Masks drawn
    # on the tool's own edge need 0; a segmenter's come out wider, by the figure its mask
    # folder's note gives (`labels.segmenter_note`), which None takes (0 without a note).
    mask_edge_px: float | None = None
    # Whether each frame's start takes the tilt of its mask's shaft axis (towards or away
    # from the camera), which comes from how the silhouette lines converge: exact from drawn
    # masks, often degrees off from a segmenter's, whose frames keep their own tilt instead,
    # turned onto the axis's image line. None: follow it unless the masks carry a
    # segmenter's note. On 8 development episodes from predicted masks, keeping it took the
    # median rotation from 3.56 to 2.81 deg; from true masks it was worse (p90 11.2 against 6.5).
    follow_axis_tilt: bool | None = None
    min_tool_pixels: int = 150  # fewer observed tool pixels: the tool is absent
    low_confidence: float = 0.5
    device: str = "cpu"

    def __post_init__(self):
        for name in ("window", "iterations", "first_iterations", "hypotheses_kept", "crop_size", "frame_downscale",
                     "winners_refresh"):
            if getattr(self, name) < 1:
                raise ValueError(f"FitConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("ssim_weight", "dice_weight", "temporal_weight"):
            if not getattr(self, name) >= 0 or math.isinf(getattr(self, name)):
                raise ValueError(f"FitConfig.{name} must be a finite weight >= 0, got {getattr(self, name)}")
        if self.mask_edge_px is not None and not -1.0 <= self.mask_edge_px <= 1.0:
            raise ValueError(f"FitConfig.mask_edge_px must be within [-1, 1] pixels, got {self.mask_edge_px}")
        if not 0.0 <= self.wrist_frozen_below <= 1.0:
            raise ValueError(f"FitConfig.wrist_frozen_below must be a share within [0, 1], got {self.wrist_frozen_below}")
        if not self.band_px > 0:
            raise ValueError(f"FitConfig.band_px must be > 0 pixels, got {self.band_px}")
        if self.softness <= 0:
            raise ValueError(f"FitConfig.softness must be > 0 pixels, got {self.softness}")
