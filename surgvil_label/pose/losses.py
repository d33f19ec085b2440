"""The paper's render-and-compare loss terms: SSIM, Dice and a temporal Charbonnier."""

from __future__ import annotations

import functools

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
    """1 - mean SSIM per image: (B, 3, H, W) in [0, 1] -> (B,); kornia's SSIM (Gaussian window, sigma 1.5,
    reflected borders, c1 = 0.01^2, c2 = 0.03^2).

    `composite` is the rendered instrument over the observed frame itself, so the
    background cancels and only the tool's appearance is compared. It is blurred first
    (Gaussian, `blur_px` sigma): video comes through optics and motion that soften
    edges, and a sharp render against a soft frame rewards a misplaced edge.

    The same sums as `kornia.metrics.ssim`, but each separable filter is a product with a
    banded (n, n) matrix, built by kornia's own filter from an identity: on the fit's
    small crops kornia's depthwise convolutions took a quarter of every optimiser step;
    the matrix products, all five maps stacked in one tensor, cost a fifth of that.
    """
    h, w = composite.shape[-2:]
    if blur_px > 0:
        size = 2 * int(round(2 * blur_px)) + 1
        composite = _filtered(composite, _filter_matrices(h, w, size, blur_px, composite))
    x, y = composite, observed
    mu_x, mu_y, xx, yy, xy = _filtered(torch.stack([x, y, x * x, y * y, x * y]), _filter_matrices(h, w, window, 1.5, x))
    c1, c2 = 0.01**2, 0.03**2
    mu_xy, mu_xx, mu_yy = mu_x * mu_y, mu_x.square(), mu_y.square()
    num = (2 * mu_xy + c1) * (2 * (xy - mu_xy) + c2)
    den = (mu_xx + mu_yy + c1) * ((xx - mu_xx) + (yy - mu_yy) + c2)
    return 1.0 - (num / (den + 1e-12)).flatten(1).mean(1)


def _filtered(image: torch.Tensor, matrices: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
    """(..., H, W) filtered along both axes: A_h @ image @ A_w^T."""
    rows, columns = matrices
    return rows @ image @ columns


@functools.lru_cache(maxsize=32)
def _filter_matrices_cached(h: int, w: int, size: int, sigma: float, device: str, dtype: torch.dtype):
    """(rows (h, h), columns (w, w)): rows @ x @ columns is kornia's Gaussian filter of x, reflected borders."""
    import kornia

    kernel = kornia.filters.get_gaussian_kernel1d(size, sigma, device=torch.device(device), dtype=dtype)
    one = torch.ones(1, 1, device=device, dtype=dtype)

    def along_width(n: int) -> torch.Tensor:
        # Row i of the filtered identity holds where input i goes: the matrix M with x M = filtered x.
        eye = torch.eye(n, device=device, dtype=dtype)[None, None]
        return kornia.filters.filter2d_separable(eye, kernel, one, border_type="reflect")[0, 0]

    return along_width(h).T.contiguous(), along_width(w)


def _filter_matrices(h: int, w: int, size: int, sigma: float, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    return _filter_matrices_cached(h, w, size, float(sigma), str(like.device), like.dtype)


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
