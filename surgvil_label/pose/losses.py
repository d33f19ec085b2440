"""The paper's render-and-compare loss terms: SSIM, Dice and a temporal Charbonnier."""

from __future__ import annotations

import torch


def dice_loss(rendered: torch.Tensor, observed: torch.Tensor, eps: float = 1.0) -> torch.Tensor:
    """1 - Dice per image: (B, H, W) soft masks -> (B,). `eps` (pixels) keeps empty views finite.

    Squared terms in the denominator (V-Net's soft Dice): 2 sum(r o) / (sum r^2 + sum o^2)
    is 1 exactly where the rendered coverage equals the observed one. With plain sums a
    soft render scores best when it is fatter than the tool, which in a small view bends
    the thin jaws and the wrist by several degrees.
    """
    overlap = (rendered * observed).flatten(1).sum(1)
    total = rendered.square().flatten(1).sum(1) + observed.square().flatten(1).sum(1)
    return 1.0 - (2.0 * overlap + eps) / (total + eps)


def ssim_loss(composite: torch.Tensor, observed: torch.Tensor, window: int = 7, blur_px: float = 1.0) -> torch.Tensor:
    """1 - mean SSIM per image: (B, 3, H, W) in [0, 1] -> (B,).

    `composite` is the rendered instrument over the observed frame itself, so the
    background cancels and only the tool's appearance is compared. It is blurred first
    (Gaussian, `blur_px` sigma): video comes through optics and motion that soften
    edges, and a sharp render against a soft frame rewards a misplaced edge.
    """
    import kornia

    if blur_px > 0:
        size = 2 * int(round(2 * blur_px)) + 1
        composite = kornia.filters.gaussian_blur2d(composite, (size, size), (blur_px, blur_px))
    return 1.0 - kornia.metrics.ssim(composite, observed, window).flatten(1).mean(1)


def charbonnier(x: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
    """sqrt(|x|^2 + eps^2) over the last dimension."""
    return torch.sqrt(x.square().sum(-1) + eps * eps)


def relative_twists(T: torch.Tensor) -> torch.Tensor:
    """xi_t = log(T_{t-1}^-1 T_t) in se(3), (N, 4, 4) -> (N-1, 6), translation first."""
    from kornia.geometry.liegroup import Se3

    relative = torch.linalg.inv(T[:-1]) @ T[1:]
    return Se3.log(Se3.from_matrix(relative))


def temporal_loss(T: torch.Tensor) -> torch.Tensor:
    """Charbonnier on the change of relative motion along a pose sequence (N, 4, 4) -> (N-2,)."""
    xi = relative_twists(T)
    return charbonnier(xi[1:] - xi[:-1])
