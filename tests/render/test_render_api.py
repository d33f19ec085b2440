"""The renderer's contract: shapes and errors, crops, dtype/device, gradients."""

import math

import pytest
import torch
import torch.nn.functional as F

from surgvil_label.instruments import load_instrument
from surgvil_label.render import Rendering, View, crop_intrinsics, render, render_views

K_FULL = torch.tensor([[110.0, 0.0, 31.5], [0.0, 110.0, 23.5], [0.0, 0.0, 1.0]])
H, W = 48, 64


def pose(dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """The wrist 8 cm ahead on the optical axis, the shaft coming in from the lower left."""
    c, s = math.cos(2.0), math.sin(2.0)
    R = torch.tensor([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]) @ torch.tensor([[0.8, 0.0, 0.6], [0.0, 1.0, 0.0], [-0.6, 0.0, 0.8]])
    T = torch.eye(4)
    T[:3, :3], T[:3, 3] = R, torch.tensor([0.0, 0.0, 0.08])
    return T[None].to(dtype), torch.tensor([[0.4, -0.3, 0.7]], dtype=dtype)


def test_outputs_have_documented_shapes_and_ranges():
    T, joints = pose()
    out = render(load_instrument("lnd"), T.repeat(2, 1, 1), joints.repeat(2, 1), K_FULL, H, W)
    assert isinstance(out, Rendering)
    assert out.mask.shape == out.depth.shape == out.signed_distance.shape == (2, H, W)
    assert out.image.shape == (2, 3, H, W)
    assert 0.0 <= out.mask.min() and out.mask.max() <= 1.0 and 0.0 <= out.image.min() and out.image.max() <= 1.0
    inside = out.signed_distance < 0
    assert 0.05 < inside.float().mean() < 0.9
    assert torch.equal(inside, out.depth > 0)  # the sign is exactly "the ray hits"
    assert ((out.depth[inside] > 0.05) & (out.depth[inside] < 0.3)).all()
    assert (out.image.sum(1)[~inside] == 0).all() and (out.image.sum(1)[inside] > 0).all()


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_output_follows_input_dtype(dtype):
    T, joints = pose(dtype)
    out = render(load_instrument("mcs"), T, joints, K_FULL, 8, 8)
    assert {out.mask.dtype, out.depth.dtype, out.image.dtype, out.signed_distance.dtype} == {dtype}


def test_native_crop_equals_slice_of_full_render():
    T, joints = pose()
    instrument = load_instrument("lnd")
    full = render(instrument, T, joints, K_FULL, H, W)
    j0, i0, j1, i1 = 10, 8, 50, 38
    K = crop_intrinsics(K_FULL, torch.tensor([j0 - 0.5, i0 - 0.5, j1 - 0.5, i1 - 0.5]), i1 - i0, j1 - j0)
    crop = render(instrument, T, joints, K, i1 - i0, j1 - j0)
    for name in ("mask", "depth", "signed_distance"):
        torch.testing.assert_close(getattr(crop, name), getattr(full, name)[:, i0:i1, j0:j1], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(crop.image, full.image[:, :, i0:i1, j0:j1], atol=1e-4, rtol=1e-4)


def test_upsampled_crop_equals_resampled_full_render():
    """A 3x crop equals the same window cut from a 3x render of the whole frame, and the
    bilinear resampling of the native full render."""
    T, joints = pose()
    instrument = load_instrument("lnd")
    s, j0, i0, j1, i1 = 3, 16, 12, 40, 36
    whole = crop_intrinsics(K_FULL, torch.tensor([-0.5, -0.5, W - 0.5, H - 0.5]), s * H, s * W)
    big = render(instrument, T, joints, whole, s * H, s * W)
    box = torch.tensor([j0 - 0.5, i0 - 0.5, j1 - 0.5, i1 - 0.5])
    crop = render(instrument, T, joints, crop_intrinsics(K_FULL, box, s * (i1 - i0), s * (j1 - j0)), s * (i1 - i0), s * (j1 - j0))
    torch.testing.assert_close(crop.signed_distance, big.signed_distance[:, s * i0 : s * i1, s * j0 : s * j1], atol=2e-3, rtol=1e-4)
    torch.testing.assert_close(crop.depth, big.depth[:, s * i0 : s * i1, s * j0 : s * j1], atol=1e-5, rtol=1e-5)

    full = render(instrument, T, joints, K_FULL, H, W)
    # Centres of the crop's pixels in full-image coordinates, as grid_sample's [-1, 1].
    u = box[0] + (torch.arange(s * (j1 - j0)) + 0.5) / s
    v = box[1] + (torch.arange(s * (i1 - i0)) + 0.5) / s
    grid = torch.stack(torch.meshgrid((v + 0.5) / H * 2 - 1, (u + 0.5) / W * 2 - 1, indexing="ij")[::-1], -1)
    resampled = F.grid_sample(full.signed_distance[:, None], grid[None], align_corners=False)[:, 0] * s
    error = (resampled - crop.signed_distance).abs()
    print(f"\n3x crop vs bilinear resampling of the full render: signed distance |err| median {error.median():.3f} px")
    assert error.median() < 0.1
    agree = ((resampled < 0) == (crop.signed_distance < 0)).float().mean()
    assert agree > 0.98


def test_crop_intrinsics_of_the_whole_image_is_identity_and_batches():
    K = crop_intrinsics(K_FULL, torch.tensor([-0.5, -0.5, W - 0.5, H - 0.5]), H, W)
    torch.testing.assert_close(K[0], K_FULL)
    boxes = torch.tensor([[-0.5, -0.5, W - 0.5, H - 0.5], [9.5, 4.5, 19.5, 14.5]])
    K2 = crop_intrinsics(K_FULL, boxes, 20, 20)
    assert K2.shape == (2, 3, 3)
    torch.testing.assert_close(K2[1], torch.tensor([[220.0, 0.0, (31.5 - 9.5) * 2 - 0.5], [0.0, 220.0, (23.5 - 4.5) * 2 - 0.5], [0.0, 0.0, 1.0]]))


@pytest.mark.parametrize(
    ("T_shape", "joints_shape", "K_shape", "message"),
    [
        ((4, 4), (1, 3), (3, 3), r"T_camera_shaft must be \(B, 4, 4\), got \(4, 4\)"),
        ((2, 4, 4), (1, 3), (3, 3), r"joints must be \(B, 3\) = \(pitch, yaw, jaw\) with B=2, got \(1, 3\)"),
        ((2, 4, 4), (2, 3), (3, 3, 3), r"K must be \(3, 3\) or \(B, 3, 3\) with B=2, got \(3, 3, 3\)"),
        ((1, 4, 4), (1, 2), (3, 3), r"joints must be \(B, 3\)"),
    ],
)
def test_wrong_shapes_raise_value_error(T_shape, joints_shape, K_shape, message):
    T = torch.eye(4).expand(*T_shape) if len(T_shape) == 3 else torch.eye(4)
    with pytest.raises(ValueError, match=message):
        render(load_instrument("lnd"), T, torch.zeros(joints_shape), torch.eye(3).expand(K_shape), 8, 8)


def test_bad_sizes_raise_value_error():
    T, joints = pose()
    with pytest.raises(ValueError, match="height and width must be positive"):
        render(load_instrument("lnd"), T, joints, K_FULL, 0, 8)
    with pytest.raises(ValueError, match="softness must be > 0"):
        render(load_instrument("lnd"), T, joints, K_FULL, 8, 8, softness=0.0)
    with pytest.raises(ValueError, match=r"box must be \(4,\) or \(B, 4\) = x0, y0, x1, y1, got \(2, 2\)"):
        crop_intrinsics(K_FULL, torch.zeros(2, 2), 8, 8)
    with pytest.raises(ValueError, match=r"K must be \(3, 3\) or \(B, 3, 3\), got \(2, 3\)"):
        crop_intrinsics(torch.zeros(2, 3), torch.zeros(4), 8, 8)


def wrist_window(dtype, size: int):
    """K of a size x size window over a 6 mm square around the wrist (8 cm away)."""
    half = 0.003 / 0.08 * 110.0  # 3 mm at 8 cm, f = 110 px
    box = torch.tensor([31.5 - half, 23.5 - half, 31.5 + half, 23.5 + half], dtype=dtype)
    return crop_intrinsics(K_FULL.to(dtype), box, size, size)[0]


@pytest.mark.parametrize("name", ["lnd", "mcs"])
def test_gradcheck_mask_wrt_pose_and_joints(name):
    instrument = load_instrument(name)
    T, joints = pose(torch.float64)
    K = wrist_window(torch.float64, 12)
    mask = render(instrument, T, joints, K, 12, 12, softness=3.0).mask
    assert 0.05 < mask.mean() < 0.95 and ((mask > 0.02) & (mask < 0.98)).sum() > 20  # edges in view

    def fn(T, joints):
        return render(instrument, T, joints, K, 12, 12, softness=3.0).mask

    torch.autograd.gradcheck(fn, (T.requires_grad_(), joints.requires_grad_()), eps=1e-7, atol=1e-6)


def test_gradcheck_depth_and_image_wrt_pose():
    """Depth and shading are smooth inside the silhouette (fixed front-most geom)."""
    instrument = load_instrument("lnd")
    T, joints = pose(torch.float64)
    K = wrist_window(torch.float64, 8)

    def fn(T):
        out = render(instrument, T, joints, K, 8, 8)
        return out.depth, out.image

    torch.autograd.gradcheck(fn, (T.requires_grad_(),), eps=1e-8, atol=1e-5)


@pytest.mark.gpu
def test_cuda_matches_cpu():
    T, joints = pose()
    instrument = load_instrument("mcs")
    K = wrist_window(torch.float32, 64)
    cpu = render(instrument, T, joints, K, 64, 64)
    gpu = render(instrument, T.cuda(), joints.cuda(), K.cuda(), 64, 64)
    for name in ("mask", "depth", "image", "signed_distance"):
        assert getattr(gpu, name).device.type == "cuda"
        torch.testing.assert_close(getattr(gpu, name).cpu(), getattr(cpu, name), atol=1e-4, rtol=1e-4)


def test_reused_winners_render_the_same_pose_exactly_and_a_nearby_one_closely():
    instrument = load_instrument("lnd")
    T, joints = pose()
    first = render(instrument, T, joints, K_FULL, H, W)
    again = render(instrument, T, joints, K_FULL, H, W, winners=first.winners)
    for name in ("mask", "depth", "image", "signed_distance"):
        torch.testing.assert_close(getattr(again, name), getattr(first, name), atol=1e-4, rtol=1e-4)
    # A small step of the pose and the joints: the stale winners change only a few edge pixels.
    moved_T = T.clone()
    moved_T[:, :3, 3] += torch.tensor([0.0003, -0.0002, 0.0005])
    moved_joints = joints + 0.03
    fresh = render(instrument, moved_T, moved_joints, K_FULL, H, W)
    reused = render(instrument, moved_T, moved_joints, K_FULL, H, W, winners=first.winners)
    assert not torch.equal(fresh.mask, first.mask)
    assert (reused.mask - fresh.mask).abs().mean() < 0.02 * fresh.mask.mean()
    hard_fresh, hard_reused = fresh.mask > 0.5, reused.mask > 0.5
    assert (hard_fresh & hard_reused).sum() / (hard_fresh | hard_reused).sum() > 0.97


def test_reused_winners_must_be_of_the_same_rendering_size():
    instrument = load_instrument("lnd")
    T, joints = pose()
    first = render(instrument, T, joints, K_FULL, H, W)
    with pytest.raises(ValueError, match="winners are of"):
        render(instrument, T, joints, K_FULL, H // 2, W, winners=first.winners)


def test_band_recomputes_the_edge_and_keeps_the_gradient_there():
    """Only pixels near the silhouette's edge are recomputed: the mask matches the full render
    to sigmoid(-band / softness), and so does its gradient, which is nil farther out."""
    instrument = load_instrument("lnd")
    T, joints = pose()
    first = render(instrument, T, joints, K_FULL, H, W, softness=0.25)
    moved_T = T.clone()
    moved_T[:, :3, 3] += torch.tensor([0.0002, -0.0001, 0.0003])
    moved_T.requires_grad_(True)

    def mask_and_gradient(band):
        out = render(instrument, moved_T, joints, K_FULL, H, W, softness=0.25, winners=first.winners, band=band)
        (gradient,) = torch.autograd.grad((out.mask * torch.linspace(0, 1, W)).sum(), moved_T)
        return out.mask, gradient

    full_mask, full_gradient = mask_and_gradient(None)
    band_mask, band_gradient = mask_and_gradient(4.0)
    assert (band_mask - full_mask).abs().max() < 1e-4
    torch.testing.assert_close(band_gradient, full_gradient, atol=1e-3 * full_gradient.abs().max().item(), rtol=1e-3)
    assert full_gradient.abs().max() > 0
    # A band too narrow for the step loses the pixels the edge has moved onto.
    narrow_mask, _ = mask_and_gradient(0.05)
    assert (narrow_mask - full_mask).abs().max() > 0.1


def test_without_depth_or_shading_no_surface_is_traced():
    instrument = load_instrument("mcs")
    T, joints = pose()
    full = render(instrument, T, joints, K_FULL, H, W)
    bare = render(instrument, T, joints, K_FULL, H, W, shade=False, depth=False)
    assert bare.depth is None and (bare.image == 0).all()
    torch.testing.assert_close(bare.mask, full.mask)
    shaded = render(instrument, T, joints, K_FULL, H, W, depth=False)  # shading traces the surface anyway
    torch.testing.assert_close(shaded.depth, full.depth)


def test_given_geom_poses_render_as_the_instrument_poses_them_and_keep_the_gradient():
    instrument = load_instrument("lnd")
    T, joints = pose()
    T.requires_grad_(True)
    links, geoms = instrument.posed(T, joints)
    assert torch.equal(links[:, instrument.tool_link], instrument.tool_pose(T, joints))
    own = render(instrument, T, joints, K_FULL, H, W)
    given = render(instrument, T, joints, K_FULL, H, W, geom_poses=geoms)
    for a, b in ((own.mask, given.mask), (own.depth, given.depth), (own.image, given.image)):
        assert torch.equal(a, b)
    (grad_own,) = torch.autograd.grad(own.mask.sum(), T)
    (grad_given,) = torch.autograd.grad(given.mask.sum(), T)
    assert torch.equal(grad_own, grad_given) and grad_own.abs().sum() > 0
    with pytest.raises(ValueError, match="geom_poses must be"):
        render(instrument, T, joints, K_FULL, H, W, geom_poses=geoms[:, :2])


def test_views_rendered_together_equal_views_rendered_apart_with_their_gradients():
    """The fit's two views in one pass: a shaded crop and an unshaded, untraced whole frame,
    in a batch of two, fresh and with reused winners, recomputed only near the edge."""
    instrument = load_instrument("mcs")
    T, joints = pose()
    T, joints = T.repeat(2, 1, 1), joints.repeat(2, 1) + torch.tensor([[0.0], [0.1]])
    crop_K = crop_intrinsics(K_FULL, torch.tensor([16.0, 8.0, 48.0, 40.0]), 32, 32)[0]
    T.requires_grad_(True)
    views = [View(crop_K, 32, 32, shade=True, depth=False), View(K_FULL, H, W, shade=False, depth=False)]
    first = render_views(instrument, T, joints, views, softness=0.25)
    reused = [View(v.K, v.height, v.width, v.shade, v.depth, winners=r.winners) for v, r in zip(views, first)]
    for case in (views, reused):
        together = render_views(instrument, T, joints, case, softness=0.25, band=12.0)
        apart = [render(instrument, T, joints, v.K, v.height, v.width, softness=0.25, shade=v.shade, depth=v.depth,
                        winners=v.winners, band=12.0) for v in case]
        for a, b in zip(together, apart):
            assert torch.equal(a.mask, b.mask) and torch.equal(a.image, b.image)
            assert (a.depth is None) == (b.depth is None)
        assert together[0].depth is not None and together[1].depth is None  # shading traces, the frame does not
        assert (together[1].image == 0).all() and (together[0].image.sum(1) > 0).any()
        weights = [torch.rand(r.mask.shape, generator=torch.Generator().manual_seed(1)) for r in together]

        def loss(renderings):
            return sum((r.mask * w).sum() for r, w in zip(renderings, weights)) + renderings[0].image.sum()

        (grad_together,) = torch.autograd.grad(loss(together), T)
        (grad_apart,) = torch.autograd.grad(loss(apart), T)
        torch.testing.assert_close(grad_together, grad_apart, rtol=1e-5, atol=1e-5 * grad_apart.abs().max().item())
    with pytest.raises(ValueError, match="at least one View"):
        render_views(instrument, T, joints, [])
