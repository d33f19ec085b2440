"""Procedural laparoscopic tissue backgrounds, rendered once per episode.

The scene is built from band-limited value noise (random grids upsampled with
``cv2.resize``): a relief height field with creases, a mottled pink/red albedo,
yellow fat lobules, branching vessels, pooled blood and wet highlights.

Colours are authored in display space and stored squared ("linear-ish"), the
inverse of the gamma-2 encoding done by :func:`surgvil_label.synth.effects.finish`.
``Tissue.rgb`` is the diffuse image only; highlights live in ``Tissue.specular``
so the compositor can tint them with the light, e.g.
``rgb + specular[..., None] * light_rgb``.
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["Tissue", "TissueStyle", "render_tissue", "sample_tissue_style"]

RGB = tuple[float, float, float]

# Breathing moves the crop by <= 1.25 * 4 px plus <= 2 px of scaling; the rest
# keeps bilinear taps inside the rendered area.
_MARGIN = 8

# Display colour of a thin film of fresh blood; thick pools shade towards the
# style's darker blood_rgb.
_FRESH_BLOOD = (0.62, 0.06, 0.05)


@dataclass(frozen=True)
class TissueStyle:
    """Everything that varies between episodes' backgrounds.

    Colours are display-space RGB in [0, 1]. Sizes are px at 960x540 scale.
    """

    tissue_rgb: RGB        # dominant pink/red surface
    deep_rgb: RGB          # darker, more saturated, well-perfused regions
    pale_rgb: RGB          # pale serosa / connective tissue
    fat_rgb: RGB
    vessel_rgb: RGB
    blood_rgb: RGB
    fat_amount: float      # fraction of the frame covered by fat, 0..0.4
    vessel_density: float  # vessel trees per 100k px
    blood_amount: float    # fraction covered by pooled blood, 0..0.1
    texture_scale: float   # multiplies every feature size
    fold_strength: float   # darkening in the creases, 0..1
    wetness: float         # fraction of pixels carrying a highlight
    breath_period: float   # s
    breath_amplitude: float  # px
    breath_angle: float    # rad, main drift direction
    breath_phase: float    # rad


def _hsv(rng: np.random.Generator, h: tuple[float, float], s: tuple[float, float],
         v: tuple[float, float]) -> RGB:
    rgb = colorsys.hsv_to_rgb(rng.uniform(*h) % 1.0, rng.uniform(*s), rng.uniform(*v))
    return (float(rgb[0]), float(rgb[1]), float(rgb[2]))


def sample_tissue_style(rng: np.random.Generator) -> TissueStyle:
    """Draw one episode's tissue style; consumes a fixed number of draws."""
    tissue = _hsv(rng, (0.975, 1.025), (0.45, 0.66), (0.74, 0.9))
    deep = _hsv(rng, (0.985, 1.02), (0.72, 0.88), (0.52, 0.68))
    pale = _hsv(rng, (0.98, 1.05), (0.25, 0.4), (0.82, 0.94))
    fat = _hsv(rng, (0.1, 0.135), (0.38, 0.58), (0.9, 1.0))
    vessel = _hsv(rng, (0.96, 1.0), (0.75, 0.92), (0.32, 0.5))
    blood = _hsv(rng, (0.99, 1.01), (0.88, 0.97), (0.3, 0.45))
    fat_amount = rng.uniform(0.05, 0.4) if rng.random() < 0.8 else 0.0
    blood_amount = rng.uniform(0.01, 0.1) if rng.random() < 0.5 else 0.0
    return TissueStyle(
        tissue_rgb=tissue, deep_rgb=deep, pale_rgb=pale, fat_rgb=fat,
        vessel_rgb=vessel, blood_rgb=blood,
        fat_amount=float(fat_amount),
        vessel_density=float(rng.uniform(0.25, 1.4)),
        blood_amount=float(blood_amount),
        texture_scale=float(rng.uniform(0.7, 1.4)),
        fold_strength=float(rng.uniform(0.2, 0.5)),
        wetness=float(rng.uniform(0.004, 0.02)),
        breath_period=float(rng.uniform(3.0, 6.0)),
        breath_amplitude=float(rng.uniform(1.0, 4.0)),
        breath_angle=float(rng.uniform(0.0, 2 * math.pi)),
        breath_phase=float(rng.uniform(0.0, 2 * math.pi)),
    )


@dataclass(frozen=True, eq=False)
class Tissue:
    """A rendered background, larger than the frame by ``margin`` on each side.

    rgb: (H+2m, W+2m, 3) float32 linear-ish diffuse colour in [0, 1].
    specular: (H+2m, W+2m) float32 wet-highlight intensity in [0, 1].
    """

    rgb: np.ndarray
    specular: np.ndarray
    margin: int
    breath_period: float = 4.0
    breath_amplitude: float = 2.0
    breath_angle: float = 0.0
    breath_phase: float = 0.0

    def _warp(self, t: float) -> np.ndarray:
        """Inverse affine map (frame px -> stored px) for breathing at time t."""
        ph = 2 * math.pi * t / self.breath_period + self.breath_phase
        # A second harmonic makes the cycle asymmetric, like real ventilation.
        d = self.breath_amplitude * (math.sin(ph) + 0.25 * math.sin(2 * ph))
        dx, dy = d * math.cos(self.breath_angle), d * math.sin(self.breath_angle)
        h, w = self.specular.shape
        cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
        half_diag = math.hypot(cx, cy)
        # Inflation: up to amplitude / 2 px at the corners, in phase with drift.
        inv = 1.0 - 0.5 * self.breath_amplitude * math.sin(ph) / half_diag
        m = self.margin
        return np.array([[inv, 0.0, cx + dx - inv * (cx - m)],
                         [0.0, inv, cy + dy - inv * (cy - m)]], dtype=np.float64)

    def frame(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Crop at time t (s): rgb (H, W, 3) and specular (H, W), float32.

        Deterministic in t: a smooth drift of breath_amplitude px with a small
        in-phase scale change, period breath_period.
        """
        m = self.margin
        h, w = self.specular.shape[0] - 2 * m, self.specular.shape[1] - 2 * m
        mat = self._warp(t)
        flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
        rgb = cv2.warpAffine(self.rgb, mat, (w, h), flags=flags,
                             borderMode=cv2.BORDER_REFLECT)
        spec = cv2.warpAffine(self.specular, mat, (w, h), flags=flags,
                              borderMode=cv2.BORDER_REFLECT)
        return rgb, spec


# --------------------------------------------------------------------------
# noise primitives


def _noise(h: int, w: int, cell: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth value noise, (h, w) float32, ~unit std, features ~cell px."""
    gh, gw = max(2, round(h / cell) + 1), max(2, round(w / cell) + 1)
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    return cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)


def _fbm(h: int, w: int, cell: float, octaves: int, rng: np.random.Generator,
         gain: float = 0.5) -> np.ndarray:
    """Fractal sum of value noise, normalised to zero mean, unit std."""
    acc = np.zeros((h, w), np.float32)
    amp = 1.0
    for i in range(octaves):
        acc += amp * _noise(h, w, max(cell / 2 ** i, 4.0), rng)
        amp *= gain
    acc -= acc.mean()
    return acc / (acc.std() + 1e-6)


def _smoothstep(lo: float, hi: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - lo) / (hi - lo), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _quantile(x: np.ndarray, q: float) -> float:
    """Quantile on a strided subsample: 16x cheaper and accurate enough."""
    return float(np.quantile(x[::4, ::4], q))


def _mix(a: np.ndarray, rgb: RGB, t: np.ndarray) -> np.ndarray:
    """Blend image a towards a flat colour by weight t (h, w)."""
    c = np.asarray(rgb, np.float32)
    return a + (c - a) * t[:, :, None]


# --------------------------------------------------------------------------
# scene layers


def _albedo(h: int, w: int, style: TissueStyle, rng: np.random.Generator) -> np.ndarray:
    """Mottled pink/red base colour (display space), (h, w, 3)."""
    s = style.texture_scale
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.asarray(style.tissue_rgb, np.float32)
    img = _mix(img, style.deep_rgb, _smoothstep(-0.4, 1.2, _fbm(h, w, 220 * s, 3, rng)))
    img = _mix(img, style.pale_rgb, 0.7 * _smoothstep(0.5, 1.8, _fbm(h, w, 160 * s, 3, rng)))
    # Fine mottling (capillary beds), stronger in red than in the other channels.
    mottle = _fbm(h, w, 20 * s, 2, rng)
    img *= 1.0 + mottle[:, :, None] * np.array([0.05, 0.09, 0.09], np.float32)
    return img


def _relief(h: int, w: int, style: TissueStyle, rng: np.random.Generator):
    """Smooth height (px), fine bumps (px), crease map and depth map in [0, 1]."""
    s = style.texture_scale
    coarse = _fbm(h, w, 260 * s, 4, rng)
    folds = _fbm(h, w, 360 * s, 2, rng, gain=0.35)
    # Zero crossings of a smooth field are long meandering lines: the folds.
    # One side ends in a sharp occluding edge, the other shades off gradually,
    # so a fold reads as a flap lying over the tissue rather than a drawn line.
    crease = np.where(folds >= 0.0, np.exp(-folds / 0.09), np.exp(-(folds / 0.035) ** 2))
    wide = np.exp(-(folds / 0.4) ** 2)
    medium = _fbm(h, w, 45 * s, 2, rng)
    bumps = _fbm(h, w, 14 * s, 2, rng)
    height = 30.0 * s * coarse - 22.0 * s * wide + 4.0 * s * medium
    depth = _smoothstep(-2.2, 1.5, coarse - 1.0 * wide)
    return height, 0.35 * bumps, crease, depth


def _fat(h: int, w: int, style: TissueStyle, rng: np.random.Generator):
    """Fat coverage (h, w) in [0, 1] and lobule dome heights (h, w) in [0, 1]."""
    s = style.texture_scale
    field = _fbm(h, w, 170 * s, 4, rng)
    # Lobules: distance to jittered grid points gives domed Voronoi cells.
    step = 24.0 * s
    gy, gx = np.mgrid[0:h + step:step, 0:w + step:step]
    jitter = rng.uniform(-0.45, 0.45, size=(2,) + gx.shape) * step
    px = np.clip(gx + jitter[0], 0, w - 1).astype(int).ravel()
    py = np.clip(gy + jitter[1], 0, h - 1).astype(int).ravel()
    seeds = np.full((h, w), 255, np.uint8)
    seeds[py, px] = 0
    dist = cv2.distanceTransform(seeds, cv2.DIST_L2, 3)
    domes = np.clip(1.0 - (dist / (0.75 * step)) ** 2, 0.0, 1.0)
    if style.fat_amount <= 0.0:
        return np.zeros((h, w), np.float32), domes
    # Lobule domes perturb the threshold so the fat border follows the lobules.
    field = field + 0.3 * domes
    thr = _quantile(field, 1.0 - style.fat_amount)
    return _smoothstep(thr - 0.1, thr + 0.2, field), domes


def _vessel_paths(h: int, w: int, style: TissueStyle, rng: np.random.Generator):
    """Branching random walks: list of (points (n, 2), start width px)."""
    s = style.texture_scale
    trees = max(1, int(round(style.vessel_density * h * w / 1e5)))
    stack = []
    for _ in range(trees):
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        stack.append((x, y, rng.uniform(0, 2 * math.pi),
                      rng.uniform(1.5, 4.5) * s, rng.uniform(200, 600) * s, 0))
    paths = []
    step = 6.0 * s
    while stack:
        x, y, ang, wd, length, depth = stack.pop()
        pts = [(x, y)]
        turn = rng.normal(0.0, 0.02)
        for _ in range(int(length / step)):
            ang += turn + rng.normal(0.0, 0.18)
            x, y = x + step * math.cos(ang), y + step * math.sin(ang)
            pts.append((x, y))
            if depth < 3 and rng.random() < 0.06:
                side = 1.0 if rng.random() < 0.5 else -1.0
                stack.append((x, y, ang + side * rng.uniform(0.5, 1.2), wd * 0.62,
                              length * rng.uniform(0.35, 0.6), depth + 1))
        paths.append((np.asarray(pts, np.float32), wd))
    return paths


def _vessels(h: int, w: int, style: TissueStyle, rng: np.random.Generator) -> np.ndarray:
    """Vessel opacity (h, w) in [0, 1]: sharp core plus a subsurface halo."""
    canvas = np.zeros((h, w), np.uint8)
    shift = 3  # sub-pixel vertex positions for cv2 drawing
    for pts, wd in _vessel_paths(h, w, style, rng):
        n = len(pts)
        fixed = np.round(pts * (1 << shift)).astype(np.int32)
        for i in range(n - 1):
            taper = wd * (1.0 - 0.5 * i / n)
            # Thin capillaries read as faint, not as 1 px hard lines.
            value = int(255 * min(1.0, 0.45 + taper / 3.0))
            cv2.line(canvas, tuple(fixed[i]), tuple(fixed[i + 1]), value,
                     max(1, int(round(taper))), cv2.LINE_AA, shift)
    core = cv2.GaussianBlur(canvas.astype(np.float32) / 255.0, (0, 0), 0.8)
    halo = cv2.GaussianBlur(core, (0, 0), 4.0)
    return np.clip(0.85 * core + 0.6 * halo, 0.0, 1.0)


def _blood(h: int, w: int, style: TissueStyle, depth: np.ndarray,
           rng: np.random.Generator):
    """Pooled blood coverage, its thickness and a wider stain, each (h, w) in [0, 1]."""
    field = _fbm(h, w, 110 * style.texture_scale, 4, rng) - 1.5 * depth
    if style.blood_amount <= 0.0:
        zero = np.zeros((h, w), np.float32)
        return zero, zero, zero
    thr = _quantile(field, 1.0 - style.blood_amount)
    pool = _smoothstep(thr - 0.04, thr + 0.1, field)
    # Thin films at the rim read bright red, thick pools almost black-red.
    thick = _smoothstep(thr, thr + 0.8, field)
    stain = _smoothstep(thr - 0.6, thr, field)
    return pool, thick, stain


def _shade(height: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diffuse term and n.h from the height field; light sits beside the lens."""
    gx = cv2.Sobel(height, cv2.CV_32F, 1, 0, ksize=3) / 8.0
    gy = cv2.Sobel(height, cv2.CV_32F, 0, 1, ksize=3) / 8.0
    inv_norm = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    lx, ly, lz = 0.18, -0.25, 0.95
    ln = math.sqrt(lx * lx + ly * ly + lz * lz)
    diffuse = np.clip((-gx * lx - gy * ly + lz) * inv_norm / ln, 0.0, 1.0)
    hx, hy, hz = lx / ln, ly / ln, lz / ln + 1.0
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    n_dot_h = np.clip((-gx * hx - gy * hy + hz) * inv_norm / hn, 0.0, 1.0)
    return diffuse, n_dot_h


def _specular(n_dot_h: np.ndarray, gloss: np.ndarray, coverage: float) -> np.ndarray:
    """Sparse highlights: keep the brightest `coverage` of gloss-weighted n.h.

    A sharp saturated core plus a faint glow, like glints on a wet surface.
    """
    raw = n_dot_h ** 120 * gloss
    lo = _quantile(raw, 1.0 - coverage)
    hi = max(_quantile(raw, 1.0 - 0.25 * coverage), lo + 1e-6)
    core = np.clip((raw - lo) / (hi - lo), 0.0, 1.0)
    glow = cv2.GaussianBlur(core, (0, 0), 2.5)
    spec = np.clip(cv2.GaussianBlur(core, (0, 0), 0.6) + 0.5 * glow, 0.0, 1.0)
    # Drop the glow's faint tail so the highlight area stays sparse.
    return np.where(spec > 0.03, spec, 0.0)


def render_tissue(width: int, height: int, style: TissueStyle,
                  rng: np.random.Generator) -> Tissue:
    """Render a (height + 2m, width + 2m) background for one episode.

    Deterministic for (style, rng state). ~0.2 s at 960x540 on two cores.
    """
    m = _MARGIN
    h, w = height + 2 * m, width + 2 * m
    s = style.texture_scale
    albedo = _albedo(h, w, style, rng)
    relief, bumps, crease, depth = _relief(h, w, style, rng)
    fat, domes = _fat(h, w, style, rng)
    vessels = _vessels(h, w, style, rng)
    pool, thick, stain = _blood(h, w, style, depth, rng)

    fat_rgb = _mix(np.asarray(style.fat_rgb, np.float32) * (0.85 + 0.15 * domes[:, :, None]),
                   style.tissue_rgb, 0.15 * (1.0 - domes) ** 2)
    albedo = albedo + (fat_rgb - albedo) * fat[:, :, None]
    # Vessels show through fat less, and mostly as a thin dark core.
    albedo = _mix(albedo, style.vessel_rgb, vessels * (0.8 - 0.3 * fat))
    albedo = _mix(albedo, style.deep_rgb, 0.45 * stain * (1.0 - fat) + 0.4 * crease)
    blood = _mix(np.broadcast_to(np.float32(_FRESH_BLOOD), albedo.shape),
                 style.blood_rgb, thick)
    albedo = albedo + (blood - albedo) * pool[:, :, None]

    # Fat lobules bulge towards the camera; pooled blood fills and flattens.
    smooth = relief + 3.0 * s * fat * domes + 1.5 * vessels - 3.0 * pool
    diffuse, _ = _shade(smooth + bumps * (1.0 - pool))
    _, n_dot_h = _shade(smooth + 0.5 * bumps * (1.0 - pool))
    lit = (0.35 + 0.65 * diffuse) * (1.0 - style.fold_strength * crease)
    lit *= 0.62 + 0.38 * np.maximum(depth, fat)
    display = albedo * lit[:, :, None]

    wet = _smoothstep(0.0, 1.5, _fbm(h, w, 120 * s, 2, rng))
    speckle = _smoothstep(-0.6, 1.0, _noise(h, w, 7.0 * s, rng))
    gloss = (wet * (1.0 - crease) + 0.6 * fat * domes + pool) * (0.5 + 0.5 * speckle)
    spec = _specular(n_dot_h, gloss, style.wetness)

    rgb = np.clip(display, 0.0, 1.0) ** 2
    return Tissue(rgb=rgb.astype(np.float32), specular=spec.astype(np.float32),
                  margin=m, breath_period=style.breath_period,
                  breath_amplitude=style.breath_amplitude,
                  breath_angle=style.breath_angle, breath_phase=style.breath_phase)
