"""Properties of the procedural tissue backgrounds and camera effects."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from surgvil_label.synth.effects import (
    CameraEffects,
    Smoke,
    add_shadow,
    composite,
    finish,
    light_field,
    motion_blur,
    sample_camera_effects,
)
from surgvil_label.synth.tissue import Tissue, render_tissue, sample_tissue_style

W, H = 160, 90


def _tissue(seed: int, **overrides) -> tuple[Tissue, object]:
    rng = np.random.default_rng(seed)
    style = dataclasses.replace(sample_tissue_style(rng), **overrides)
    return render_tissue(W, H, style, rng), style


@pytest.fixture(scope="module")
def tissue() -> Tissue:
    return _tissue(3)[0]


def _effects(**overrides) -> CameraEffects:
    base = CameraEffects(light_rgb=(1.0, 1.0, 1.0), falloff=0.5, vignetting=0.3,
                         noise_sigma=0.01, haze=0.0, defocus_sigma=0.0, exposure=1.0)
    return dataclasses.replace(base, **overrides)


# ---------------------------------------------------------------- tissue


def test_tissue_deterministic_per_seed():
    a, b, c = _tissue(7)[0], _tissue(7)[0], _tissue(8)[0]
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.specular, b.specular)
    assert not np.array_equal(a.rgb, c.rgb)


def test_style_sampling_deterministic_and_varied():
    s1 = sample_tissue_style(np.random.default_rng(1))
    assert s1 == sample_tissue_style(np.random.default_rng(1))
    assert s1 != sample_tissue_style(np.random.default_rng(2))


def test_tissue_shapes_dtypes_ranges(tissue):
    m = tissue.margin
    assert m >= 4
    assert tissue.rgb.shape == (H + 2 * m, W + 2 * m, 3)
    assert tissue.specular.shape == (H + 2 * m, W + 2 * m)
    for arr in (tissue.rgb, tissue.specular):
        assert arr.dtype == np.float32
        assert arr.min() >= 0.0 and arr.max() <= 1.0


@pytest.mark.parametrize("seed", range(6))
def test_tissue_is_predominantly_red(seed):
    mean = _tissue(seed)[0].rgb.reshape(-1, 3).mean(axis=0)
    assert mean[0] > mean[1] and mean[0] > mean[2]


def _yellow_fraction(rgb: np.ndarray) -> float:
    r, g, b = np.sqrt(rgb).transpose(2, 0, 1)  # judge in display space
    return float(np.mean((g > 0.55 * r) & (g > 1.3 * b) & (r > 0.2)))


def test_fat_present_when_style_says_so():
    fatty = _tissue(4, fat_amount=0.3)[0]
    lean = _tissue(4, fat_amount=0.0)[0]
    assert _yellow_fraction(fatty.rgb) > 0.15
    assert _yellow_fraction(lean.rgb) < 0.02


def test_specular_sparse_but_bright():
    for seed in range(4):
        spec = _tissue(seed)[0].specular
        assert spec.max() > 0.95
        assert np.mean(spec > 0.0) < 0.05


def test_frame_crop_and_breathing(tissue):
    rgb, spec = tissue.frame(0.0)
    assert rgb.shape == (H, W, 3) and spec.shape == (H, W)
    assert rgb.dtype == np.float32 and spec.dtype == np.float32
    again, _ = tissue.frame(0.0)
    assert np.array_equal(rgb, again)
    # Over a breathing cycle the image moves, but only by a few pixels.
    later = [tissue.frame(t)[0] for t in np.linspace(0.5, 6.0, 12)]
    assert any(not np.allclose(rgb, f) for f in later)
    m = tissue.margin
    centre = tissue.rgb[m:m + H, m:m + W]
    assert all(np.abs(f - centre).mean() < 0.1 for f in later)


# ---------------------------------------------------------------- effects


def test_camera_effects_sampling():
    e1 = sample_camera_effects(np.random.default_rng(5))
    assert e1 == sample_camera_effects(np.random.default_rng(5))
    draws = [sample_camera_effects(np.random.default_rng(s)) for s in range(200)]
    assert all(0.003 <= e.noise_sigma <= 0.02 for e in draws)
    assert all(0.0 <= e.haze <= 0.4 for e in draws)
    no_smoke = np.mean([e.haze == 0.0 for e in draws])
    assert 0.25 < no_smoke < 0.55


def test_light_field_bright_centre_dark_corners():
    light = light_field(W, H, _effects(light_rgb=(1.05, 1.0, 0.9)))
    assert light.shape[:2] == (H, W) and light.dtype == np.float32
    centre, corner = light[H // 2, W // 2], light[0, 0]
    assert np.all(centre > corner)
    assert centre[0] > centre[1] > centre[2]


def test_smoke_zero_without_haze_and_bounded_with_it():
    rng = np.random.default_rng(0)
    alpha, colour = Smoke(W, H, _effects(haze=0.0), rng).frame(1.0)
    assert alpha.shape == (H, W, 1) and not alpha.any() and colour.shape == (3,)
    smoke = Smoke(W, H, _effects(haze=0.3), np.random.default_rng(1))
    a1, _ = smoke.frame(1.0)
    assert 0.0 < a1.mean() and a1.max() <= 0.3 + 1e-6
    assert np.array_equal(a1, Smoke(W, H, _effects(haze=0.3),
                                    np.random.default_rng(1)).frame(1.0)[0])
    assert not np.array_equal(a1, smoke.frame(3.0)[0])


def _bar() -> tuple[np.ndarray, np.ndarray]:
    alpha = np.zeros((H, W), np.float32)
    alpha[30:60, 60:100] = 1.0
    rgb = np.zeros((H, W, 3), np.float32)
    rgb[..., 1] = 0.7
    return rgb, alpha


def test_motion_blur_zero_velocity_is_identity():
    rgb, alpha = _bar()
    out_rgb, out_a = motion_blur(rgb, alpha, (0.0, 0.0), 1.0)
    assert np.array_equal(out_rgb, rgb) and np.array_equal(out_a, alpha)
    out_rgb, out_a = motion_blur(rgb, alpha, (3.0, 0.0), 0.2)  # 0.6 px
    assert np.array_equal(out_a, alpha)


def test_motion_blur_spreads_along_velocity_only():
    rgb, alpha = _bar()
    out_rgb, out_a = motion_blur(rgb, alpha, (12.0, 0.0), 1.0)
    assert out_a[45, 102] > 0.05 and out_a[45, 57] > 0.05  # beyond x edges
    assert out_a[27, 80] == 0.0 and out_a[62, 80] == 0.0   # not beyond y edges
    assert abs(out_a.sum() - alpha.sum()) < 1e-2 * alpha.sum()
    covered = out_a > 0.05
    assert np.allclose(out_rgb[covered], (0.0, 0.7, 0.0), atol=1e-4)  # straight colour kept


def test_motion_blur_vertical():
    rgb, alpha = _bar()
    _, out_a = motion_blur(rgb, alpha, (0.0, -10.0), 1.0)
    assert out_a[27, 80] > 0.05 and out_a[45, 57] == 0.0


def test_composite_exact_at_alpha_extremes():
    rng = np.random.default_rng(0)
    bg = rng.random((H, W, 3), dtype=np.float32)
    fg = rng.random((H, W, 3), dtype=np.float32)
    assert np.array_equal(composite(bg, fg, np.zeros((H, W), np.float32)), bg)
    assert np.array_equal(composite(bg, fg, np.ones((H, W), np.float32)), fg)
    half = composite(bg, fg, np.full((H, W, 1), 0.5, np.float32))
    assert half.dtype == np.float32 and np.allclose(half, (bg + fg) / 2, atol=1e-6)


def test_add_shadow_darkens_offset_region_only():
    bg = np.full((H, W, 3), 0.5, np.float32)
    _, alpha = _bar()
    out = add_shadow(bg, alpha, (20, 0), 0.6, 2.0)
    assert out.dtype == np.float32 and out.shape == bg.shape
    assert out[45, 110, 0] < 0.3           # under the shifted mask
    assert out[45, 40, 0] == pytest.approx(0.5)  # opposite side untouched
    assert np.array_equal(bg, np.full((H, W, 3), 0.5, np.float32))


def test_finish_uint8_with_expected_noise():
    img = np.full((H * 4, W * 4, 3), 0.25, np.float32)  # display 0.5
    light = np.ones_like(img)
    zeros = np.zeros(img.shape[:2] + (1,), np.float32)
    for sigma in (0.005, 0.02):
        out = finish(img, light, zeros, np.ones(3, np.float32),
                     _effects(noise_sigma=sigma), np.random.default_rng(0))
        assert out.dtype == np.uint8 and out.shape == img.shape
        assert abs(out.mean() / 255.0 - 0.5) < 0.01
        assert abs(out.std() / 255.0 - sigma) < 0.25 * sigma + 0.0015


def test_finish_deterministic_for_rng():
    rng = np.random.default_rng(2)
    t, _ = _tissue(2)
    eff = sample_camera_effects(rng)
    eff = dataclasses.replace(eff, haze=0.2)
    light = light_field(W, H, eff)
    a, c = Smoke(W, H, eff, rng).frame(0.5)
    rgb, spec = t.frame(0.5)
    outs = [finish(rgb, light, a, c, eff, np.random.default_rng(9)) for _ in range(2)]
    assert np.array_equal(*outs)
    other = finish(rgb, light, a, c, eff, np.random.default_rng(10))
    assert not np.array_equal(outs[0], other)
