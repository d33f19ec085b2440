"""Per-frame lighting and camera effects for synthetic endoscopic video.

Conventions shared with :mod:`surgvil_label.synth.tissue`:

* images are float32 RGB (never BGR) in "linear-ish" units, where display value
  = sqrt(linear) (a gamma-2 encoding, close to sRGB and far cheaper than a
  ``pow`` per pixel);
* alpha maps are float32 in [0, 1], shape (H, W) unless stated otherwise;
* ``finish`` is the only step that produces display-space uint8.

A frame is typically assembled as::

    bg = add_shadow(tissue_rgb, tool_alpha, (6, 9), 0.5, 7.0)
    rgb, a = motion_blur(tool_rgb, tool_alpha, velocity, effects.exposure)
    img = composite(bg, rgb, a)
    smoke_a, smoke_rgb = smoke.frame(t)
    out = finish(img, light, smoke_a, smoke_rgb, effects, rng)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "CameraEffects",
    "Smoke",
    "add_shadow",
    "composite",
    "finish",
    "light_field",
    "motion_blur",
    "sample_camera_effects",
]


def _normal_quantile_lut() -> np.ndarray:
    """Unit-std inverse normal CDF at the 256 byte mid-quantiles, float32.

    Indexing it with random bytes gives Gaussian-like noise for the cost of one
    LUT; a Gaussian generator alone takes ~18 ms per 960x540x3 frame.
    """
    p = (np.arange(256) + 0.5) / 256.0
    lo, hi = np.full(256, -6.0), np.full(256, 6.0)
    cdf = np.vectorize(lambda z: 0.5 * (1.0 + math.erf(z / math.sqrt(2.0))))
    for _ in range(50):  # bisection: 2^-50 of 12 is far below float32 precision
        mid = (lo + hi) / 2.0
        below = cdf(mid) < p
        lo, hi = np.where(below, mid, lo), np.where(below, hi, mid)
    q = (lo + hi) / 2.0
    return (q / q.std()).astype(np.float32)


_NORMAL_LUT = _normal_quantile_lut()


@dataclass(frozen=True)
class CameraEffects:
    """Per-episode camera and illumination parameters.

    light_rgb: multiplicative light colour, each channel near 1 (warm to cool).
    falloff: strength of the radial fall-off of the endoscope's own light
        (0 = flat); the light sits at the lens, so the centre is brightest.
    vignetting: optical corner darkening, 0..~0.6.
    noise_sigma: sensor noise std in display units of [0, 1], 0.003..0.02.
    haze: peak smoke opacity, 0 (no smoke) .. 0.4.
    defocus_sigma: Gaussian sigma of the global optics blur, px.
    exposure: fraction of the frame interval the shutter is open; scales
        motion-blur length (blur px = velocity px/frame * exposure).
    """

    light_rgb: tuple[float, float, float]
    falloff: float
    vignetting: float
    noise_sigma: float
    haze: float
    defocus_sigma: float
    exposure: float


def sample_camera_effects(rng: np.random.Generator) -> CameraEffects:
    """Draw one episode's camera effects; consumes a fixed number of draws."""
    warmth = rng.uniform(-1.0, 1.0)
    light = (1.0 + 0.06 * warmth, 1.0, 1.0 - 0.08 * warmth)
    falloff = rng.uniform(0.25, 0.75)
    vignetting = rng.uniform(0.1, 0.6)
    noise_sigma = math.exp(rng.uniform(math.log(0.003), math.log(0.02)))
    has_smoke = rng.random() >= 0.4
    haze = rng.uniform(0.05, 0.4)
    defocus = rng.uniform(0.0, 1.2)
    exposure = rng.uniform(0.3, 1.0)
    return CameraEffects(
        light_rgb=light,
        falloff=float(falloff),
        vignetting=float(vignetting),
        noise_sigma=float(noise_sigma),
        haze=float(haze) if has_smoke else 0.0,
        defocus_sigma=float(defocus),
        exposure=float(exposure),
    )


def light_field(width: int, height: int, effects: CameraEffects) -> np.ndarray:
    """Multiplicative illumination, (H, W, 3) float32, precomputed per episode.

    It has three channels because it carries the light colour; it broadcasts
    against (H, W, 3) images exactly as an (H, W, 1) map would.
    """
    y, x = np.ogrid[0:height, 0:width]
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    # r = 1 at the image corner, so parameters mean the same at any size.
    r2 = ((x - cx) ** 2 + (y - cy) ** 2) / (cx * cx + cy * cy)
    # The light rides on the scope: an inverse-square-like spot, boosted at the
    # centre so the mean frame brightness stays near 1.
    spot = (1.0 + 0.6 * effects.falloff) / (1.0 + 2.5 * effects.falloff * r2)
    vignette = np.clip(1.0 - effects.vignetting * r2 * r2, 0.0, 1.0)
    gain = (spot * vignette).astype(np.float32)
    colour = np.asarray(effects.light_rgb, dtype=np.float32)
    return gain[:, :, None] * colour


def _periodic_noise(size: int, rng: np.random.Generator, beta: float = 3.0) -> np.ndarray:
    """Tileable 1/f^beta noise (size, size) float32 with zero mean, unit std."""
    white = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size)
    k = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    k[0, 0] = 1.0
    spectrum = np.fft.fft2(white) / k ** (beta / 2.0)
    spectrum[0, 0] = 0.0
    field = np.fft.ifft2(spectrum).real
    return ((field - field.mean()) / field.std()).astype(np.float32)


class Smoke:
    """Drifting electrocautery smoke / lens haze, deterministic in t.

    Two tileable noise layers scroll in different directions; they are summed
    at quarter resolution and upsampled once, so a 960x540 frame costs ~0.5 ms.
    """

    _TILE = 96

    def __init__(self, width: int, height: int, effects: CameraEffects,
                 rng: np.random.Generator) -> None:
        self._size = (int(width), int(height))
        self._haze = float(effects.haze)
        # Draw everything even without smoke so downstream rng use is stable.
        self._layers = [_periodic_noise(self._TILE, rng) for _ in range(2)]
        self._scale = max(width, height) / 40.0  # output px per tile px
        self._velocity = rng.uniform(-1.0, 1.0, size=(2, 2)) * (3.0, 1.5)
        self._pulse = rng.uniform(0.3, 0.9), rng.uniform(0.0, 2 * math.pi)
        grey = rng.uniform(0.75, 0.92)
        tint = rng.uniform(-0.03, 0.03)
        self._colour = np.array([grey + tint, grey, grey - tint], dtype=np.float32)
        zeros = np.zeros((height, width, 1), dtype=np.float32)
        zeros.flags.writeable = False
        self._zeros = zeros

    def frame(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Alpha (H, W, 1) float32 in [0, haze] and smoke colour (3,) float32.

        With haze == 0 the alpha is a shared read-only zero array.
        """
        if self._haze <= 0.0:
            return self._zeros, self._colour
        w, h = self._size
        # Smoke has no detail finer than a few tens of px: build it at 1/4
        # resolution and upsample once.
        lw, lh = max(2, w // 4), max(2, h // 4)
        s = 4.0 / self._scale
        acc = np.zeros((lh, lw), np.float32)
        for layer, (vx, vy) in zip(self._layers, self._velocity):
            ox = (vx * t) % self._TILE
            oy = (vy * t) % self._TILE
            m = np.array([[s, 0.0, ox], [0.0, s, oy]], dtype=np.float64)
            acc += cv2.warpAffine(layer, m, (lw, lh),
                                  flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                  borderMode=cv2.BORDER_WRAP)
        rate, phase = self._pulse
        density = self._haze * (0.85 + 0.15 * math.sin(rate * t + phase))
        # Mostly a veil with wispy denser/thinner patches, never above haze.
        low = np.clip(0.6 + 0.21 * acc, 0.0, 1.0) * density
        alpha = cv2.resize(low, (w, h), interpolation=cv2.INTER_LINEAR)
        return alpha[:, :, None], self._colour


def _line_kernel(dx: float, dy: float) -> np.ndarray:
    """Normalised box kernel along the segment [-d/2, d/2], bilinearly splatted."""
    length = math.hypot(dx, dy)
    r = int(math.ceil(length / 2.0)) + 1
    k = np.zeros((2 * r + 1, 2 * r + 1), dtype=np.float64)
    s = np.linspace(-0.5, 0.5, max(2, int(math.ceil(length * 3))))
    px, py = r + s * dx, r + s * dy
    x0, y0 = np.floor(px).astype(int), np.floor(py).astype(int)
    fx, fy = px - x0, py - y0
    for ox, oy, wgt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                        (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(k, (y0 + oy, x0 + ox), wgt)
    return (k / k.sum()).astype(np.float32)


def motion_blur(rgb: np.ndarray, alpha: np.ndarray, velocity_px: tuple[float, float],
                exposure: float) -> tuple[np.ndarray, np.ndarray]:
    """Directional blur of a foreground layer along its image velocity.

    rgb: (H, W, 3) float32 *straight* (not premultiplied) colour.
    alpha: (H, W) float32 coverage in [0, 1].
    velocity_px: (vx, vy) image velocity in px per frame; the blur is centred,
        i.e. the layer is assumed rendered at mid-exposure.
    exposure: shutter fraction; blur length = |velocity| * exposure px.
    Returns straight rgb (H, W, 3) and alpha (H, W), float32. When the blur
    is shorter than 1 px the inputs are returned unchanged (same objects).
    """
    dx, dy = velocity_px[0] * exposure, velocity_px[1] * exposure
    if math.hypot(dx, dy) < 1.0:
        return rgb, alpha
    kernel = _line_kernel(dx, dy)
    r = kernel.shape[0] // 2
    ys, xs = np.nonzero(alpha > 0)
    if ys.size == 0:
        return rgb, alpha
    h, w = alpha.shape
    y0, y1 = max(ys.min() - r, 0), min(ys.max() + r + 1, h)
    x0, x1 = max(xs.min() - r, 0), min(xs.max() + r + 1, w)
    a = alpha[y0:y1, x0:x1]
    # Blur premultiplied colour so transparent pixels contribute no colour.
    layer = np.dstack([rgb[y0:y1, x0:x1] * a[:, :, None], a]).astype(np.float32)
    blurred = cv2.filter2D(layer, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    # FFT-based filtering leaves ~1e-16 ringing; zero it so "alpha > 0" stays
    # a faithful coverage mask for labels.
    out_a = np.clip(blurred[:, :, 3], 0.0, 1.0)
    out_a[out_a < 1e-4] = 0.0
    safe = np.maximum(out_a, 1e-6)[:, :, None]
    out_rgb_crop = np.where(out_a[:, :, None] > 1e-6, blurred[:, :, :3] / safe,
                            rgb[y0:y1, x0:x1])
    out_rgb, out_alpha = rgb.copy(), np.zeros_like(alpha)
    out_rgb[y0:y1, x0:x1] = np.clip(out_rgb_crop, 0.0, 1.0)
    out_alpha[y0:y1, x0:x1] = out_a
    return out_rgb, out_alpha


def composite(background: np.ndarray, fg_rgb: np.ndarray, fg_alpha: np.ndarray) -> np.ndarray:
    """Porter-Duff "over" with straight colour: bg * (1 - a) + fg * a.

    background, fg_rgb: (H, W, 3) float32; fg_alpha: (H, W) or (H, W, 1).
    Written in this form so alpha 0 / 1 reproduce background / foreground
    bit-exactly. Returns (H, W, 3) float32.
    """
    a = fg_alpha[:, :, None] if fg_alpha.ndim == 2 else fg_alpha
    a = a.astype(np.float32, copy=False)
    return (background * (1.0 - a) + fg_rgb * a).astype(np.float32, copy=False)


def add_shadow(background: np.ndarray, fg_alpha: np.ndarray, offset_px: tuple[int, int],
               strength: float, blur_px: float) -> np.ndarray:
    """Darken the background under a soft, offset copy of the foreground mask.

    offset_px: (dx, dy) integer shift of the shadow relative to the instrument
        (the scope light is beside the lens, so shadows are short and offset).
    strength: darkening at full shadow, 0..1. blur_px: Gaussian sigma in px.
    Apply before ``composite`` so the instrument covers its own shadow.
    Returns (H, W, 3) float32; the input is not modified.
    """
    h, w = fg_alpha.shape[:2]
    dx, dy = int(offset_px[0]), int(offset_px[1])
    shifted = np.zeros((h, w), dtype=np.float32)
    src = fg_alpha.reshape(h, w)
    if abs(dx) < w and abs(dy) < h:
        shifted[max(dy, 0):h + min(dy, 0), max(dx, 0):w + min(dx, 0)] = \
            src[max(-dy, 0):h + min(-dy, 0), max(-dx, 0):w + min(-dx, 0)]
    if blur_px >= 4.0:
        # A wide blur loses nothing at quarter resolution and costs a sixteenth.
        small = cv2.resize(shifted, (max(w // 4, 1), max(h // 4, 1)), interpolation=cv2.INTER_AREA)
        small = cv2.GaussianBlur(small, (0, 0), float(blur_px) / 4)
        shifted = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    elif blur_px > 0.3:
        shifted = cv2.GaussianBlur(shifted, (0, 0), float(blur_px))
    shade = 1.0 - float(strength) * np.clip(shifted, 0.0, 1.0)
    return cv2.multiply(background, cv2.merge([shade, shade, shade]))


def finish(img: np.ndarray, light: np.ndarray, smoke_alpha: np.ndarray,
           smoke_rgb: np.ndarray, effects: CameraEffects,
           rng: np.random.Generator) -> np.ndarray:
    """Turn a linear-ish scene into the camera's uint8 RGB frame.

    img: (H, W, 3) float32 scene radiance; light: (H, W, 3) or (H, W, 1) from
    ``light_field``; smoke_alpha: (H, W, 1) or (H, W) in [0, 1]; smoke_rgb: (3,).
    Order: illumination, smoke (lit by the same scope light), optics blur,
    gamma-2 encode, sensor noise of std ``noise_sigma`` in display units,
    round/clip. Returns (H, W, 3) uint8 RGB.
    """
    x = img.astype(np.float32, copy=False)
    if effects.haze > 0.0 and np.any(smoke_alpha):
        # Smoke is lit by the same scope light, so blending before the light
        # multiply is exact: c + (img - c) * (1 - a). cv2 ops, each taking a
        # per-channel scalar, avoid numpy's broadcast temporaries.
        keep = 1.0 - smoke_alpha.reshape(x.shape[0], x.shape[1])
        c = tuple(float(v) for v in smoke_rgb) + (0.0,)
        x = cv2.add(cv2.multiply(cv2.subtract(x, c), cv2.merge([keep] * 3)), c)
    x = cv2.multiply(x, light) if light.shape == x.shape else x * light
    if effects.defocus_sigma >= 0.3:
        x = cv2.GaussianBlur(x, (0, 0), effects.defocus_sigma)
    x = cv2.sqrt(cv2.max(x, 0.0).astype(np.float32, copy=False))
    h, w = x.shape[:2]
    codes = np.frombuffer(rng.bytes(h * w * 3), dtype=np.uint8).reshape(h, w, 3)
    noise = cv2.LUT(codes, _NORMAL_LUT * np.float32(255.0 * effects.noise_sigma))
    x = cv2.scaleAdd(x, 255.0, noise)
    # max(., 0) first: convertScaleAbs would mirror negative values.
    return cv2.convertScaleAbs(cv2.max(x, 0.0))
