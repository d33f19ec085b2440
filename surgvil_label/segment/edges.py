"""Edge-aware upsampling of the segmenter's probabilities: a guided filter on the frame.

The network sees the frame at about 0.6 of its size, where the needle's thread is a pixel
wide and an edge is placed to a working pixel; upsampled bilinearly, both come out
blurred. The guided filter (He, Sun and Tang, "Guided Image Filtering", 2010) fits, in
each small window, the probabilities as a linear function of the frame's brightness, so
they step where the frame does. kornia has it (`kornia.filters.guided_blur`), but its box
means are convolutions: about 0.8 s per 960x540 frame on a 2-core CPU, over twenty times
the network. Box means as shifted sums take the whole filter to about 20 ms there, on any device.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F


def guided_filter(guide: torch.Tensor, source: torch.Tensor, radius: int, eps: float) -> torch.Tensor:
    """`source` (N, C, H, W) smoothed along the edges of `guide` (N, 1, H, W), windows 2 radius + 1 wide.

    `eps` regularises the fit in squared guide units: contrast in the guide below about
    its square root is smoothed over, stronger edges are kept.
    """
    mean_guide, mean_square = _box_mean(torch.cat([guide, guide * guide], dim=1), radius).split(1, dim=1)
    mean_source, mean_product = _box_mean(torch.cat([source, guide * source], dim=1), radius).chunk(2, dim=1)
    slope = (mean_product - mean_guide * mean_source) / (mean_square - mean_guide * mean_guide + eps)
    offset = mean_source - slope * mean_guide
    mean_slope, mean_offset = _box_mean(torch.cat([slope, offset], dim=1), radius).chunk(2, dim=1)
    return mean_slope * guide + mean_offset


def _box_mean(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Mean over (2 radius + 1)^2 windows, the border replicated."""
    k = 2 * radius + 1
    h, w = x.shape[-2:]
    padded = F.pad(x, (radius,) * 4, mode="replicate")
    rows = sum(padded[..., i:i + h, :] for i in range(k))
    return sum(rows[..., j:j + w] for j in range(k)) / (k * k)
