"""Pinhole intrinsics of rendered windows and the camera rays through their pixels.

Pixel convention (OpenCV): pixel (i, j) is centred on the integer coordinates (u=j, v=i)
and covers [j - 0.5, j + 0.5) x [i - 0.5, i + 0.5) of the continuous image plane, so a
W x H image spans [-0.5, W - 0.5) x [-0.5, H - 0.5).
"""

from __future__ import annotations

import torch
from torch import Tensor


def crop_intrinsics(K: Tensor, box: Tensor, height: int, width: int) -> Tensor:
    """Intrinsics of a window of the image rendered at `height` x `width` pixels.

    Args:
        K: (3, 3) or (B, 3, 3) pinhole intrinsics of the full image, pixels.
        box: (4,) or (B, 4) window `x0, y0, x1, y1` as pixel EDGE coordinates of the full
            image: the window covers [x0, x1) x [y0, y1) of its continuous image plane, where
            full-image pixel j covers [j - 0.5, j + 0.5). The whole W x H image is
            `(-0.5, -0.5, W - 0.5, H - 0.5)`; the pixels j0..j1-1, i0..i1-1 are
            `(j0 - 0.5, i0 - 0.5, j1 - 0.5, i1 - 0.5)`.
        height, width: pixels of the rendered window.
    Returns:
        (B, 3, 3) intrinsics of the window (B = 1 when both inputs are unbatched), in K's
        dtype and device; differentiable w.r.t. K and box.

    A point at full-image coordinate x lands at window coordinate (x - x0) * width /
    (x1 - x0) - 0.5, so the window is another pinhole camera: K_window = A K.
    """
    if height <= 0 or width <= 0:
        raise ValueError(f"window size must be positive, got {height}x{width}")
    K = _batched(K, (3, 3), "K", "(3, 3) or (B, 3, 3)")
    box = _batched(box.to(K), (4,), "box", "(4,) or (B, 4) = x0, y0, x1, y1")
    if K.shape[0] != box.shape[0] and 1 not in (K.shape[0], box.shape[0]):
        raise ValueError(f"K has batch {K.shape[0]} but box has batch {box.shape[0]}")
    x0, y0, x1, y1 = box.unbind(-1)
    sx, sy = width / (x1 - x0), height / (y1 - y0)
    zero, one = torch.zeros_like(sx), torch.ones_like(sx)
    A = torch.stack([
        torch.stack([sx, zero, -x0 * sx - 0.5], -1),
        torch.stack([zero, sy, -y0 * sy - 0.5], -1),
        torch.stack([zero, zero, one], -1),
    ], dim=-2)
    return A @ K


def pixel_grid(height: int, width: int, like: Tensor) -> Tensor:
    """(3, H*W) homogeneous pixel centres [u, v, 1], row-major (v outer)."""
    v, u = torch.meshgrid(
        torch.arange(height, device=like.device, dtype=like.dtype),
        torch.arange(width, device=like.device, dtype=like.dtype),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)])


def _batched(x: Tensor, shape: tuple[int, ...], name: str, expected: str) -> Tensor:
    if x.shape == shape:
        return x[None]
    if x.ndim == len(shape) + 1 and x.shape[1:] == shape:
        return x
    raise ValueError(f"{name} must be {expected}, got {tuple(x.shape)}")
