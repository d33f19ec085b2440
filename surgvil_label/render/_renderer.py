"""Differentiable render-and-compare renderer of an Instrument's primitive geoms.

Two passes. The all-pairs pass (no autograd) queries every pixel ray against every geom,
batched per kind over (B, G_kind, H*W): it finds, per pixel, the geom and the SDF
candidate with the smallest signed distance, and the front-most geom the ray enters. The
differentiable pass then recomputes only those per-pixel winners from their closed forms
(t included) on gathered (N,) tensors. The result is the exact gradient of the values
returned, at about 1/G of the cost of building the autograd graph over all pairs.

An optimiser's small steps rarely change which geom is nearest a pixel: passing the
winners of an earlier rendering back (`winners=`) skips the all-pairs pass and
recomputes only theirs. Pixels whose winner has changed since then are slightly off
(a distance to the second-nearest geom), so a loop should render afresh now and then.

`render_views` renders several windows of the same configurations (a wrist crop and the
whole frame, say): each view has its own all-pairs pass, and their pixels share one
differentiable pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields

import torch
from torch import Tensor

from surgvil_label.instruments import Instrument
from surgvil_label.render._camera import pixel_grid
from surgvil_label.render._geoms import KIND_ORDER, GeomTable, geom_table
from surgvil_label.render._primitives import PRIMITIVES, along
from surgvil_label.render._shading import shade_hits


@dataclass
class Rendering:
    """What `render` returns; all on the inputs' device and dtype.

    mask: (B, H, W) soft silhouette in [0, 1], sigmoid(-signed_distance / softness).
    depth: (B, H, W) camera-frame z (metres) of the first surface hit; 0 where the ray
        misses every geom; None when rendered with depth=False and shade=False.
    image: (B, 3, H, W) shaded colour in [0, 1]; 0 where no geom is hit (and everywhere
        when rendered with shade=False).
    signed_distance: (B, H, W) min over geoms of the ray-to-geom signed distance in
        rendered pixels, negative inside the silhouette.
    winners: which geom each pixel's values come from (no autograd), for `render(winners=)`.
    """

    mask: Tensor
    depth: Tensor | None
    image: Tensor
    signed_distance: Tensor
    winners: Winners


@dataclass
class Winners:
    """Per-pixel results of the all-pairs pass, flattened to (B*P,)."""

    distance: Tensor  # min over geoms of signed distance / t (metres per unit t)
    geom: Tensor  # sorted geom index of that minimum
    candidate: Tensor  # which SDF candidate of that geom
    front: Tensor  # sorted geom index of the front-most entry
    hit: Tensor  # bool: the ray enters some geom


def render(
    instrument: Instrument,
    T_camera_shaft: Tensor,
    joints: Tensor,
    K: Tensor,
    height: int,
    width: int,
    *,
    softness: float = 0.5,
    shade: bool = True,
    depth: bool = True,
    winners: Winners | None = None,
    band: float | None = None,
    geom_poses: Tensor | None = None,
) -> Rendering:
    """Renders the instrument in configurations (T_camera_shaft, joints) through K.

    Args:
        instrument: its geoms are posed by `instrument.forward_kinematics`.
        T_camera_shaft: (B, 4, 4) shaft frame in the OpenCV camera frame, metres.
        joints: (B, 3) pitch, yaw, jaw in radians.
        K: (3, 3) or (B, 3, 3) pinhole intrinsics of the rendered window, pixels (pixel
            centres at integer coordinates; see `crop_intrinsics` for windows).
        height, width: size of the rendered window, pixels.
        softness: width of the mask's sigmoid edge, rendered pixels.
        shade: compute `image` (Lambert + Blinn-Phong, light at the camera centre).
        depth: compute `depth` (it comes with shading anyway); without either, no surface is traced.
        winners: `Rendering.winners` of an earlier call of the same batch, window and
            size, whose poses were close to these: reused instead of searching all geoms.
        band: recompute, with gradient, only the pixels within this many rendered pixels
            of the winners' silhouette edge. Farther pixels keep the winners' distance,
            without gradient: their mask is saturated (0 or 1 to within
            sigmoid(-band / softness)) unless the poses have moved that far since.
        geom_poses: (B, G, 4, 4) `instrument.forward_kinematics(T_camera_shaft, joints)`,
            where the caller has them already (from `instrument.posed`, whose link poses
            it needs too).
    Returns:
        A Rendering in T_camera_shaft's dtype and device, differentiable w.r.t.
        T_camera_shaft, joints and K.
    """
    view = View(K, height, width, shade, depth, winners)
    return render_views(instrument, T_camera_shaft, joints, [view], softness=softness, band=band,
                        geom_poses=geom_poses)[0]


@dataclass(frozen=True)
class View:
    """One window for `render_views`: `render`'s arguments of the same names."""

    K: Tensor
    height: int
    width: int
    shade: bool = True
    depth: bool = True
    winners: Winners | None = None


def render_views(instrument: Instrument, T_camera_shaft: Tensor, joints: Tensor, views: Sequence[View], *,
                 softness: float = 0.5, band: float | None = None, geom_poses: Tensor | None = None) -> list[Rendering]:
    """`render` of several windows of the same configurations, one Rendering per view.

    The views' pixels go through the differentiable pass together: that pass is a few
    hundred small tensor operations whatever the pixel count, so on a CPU a second view
    rendered apart (the fit's whole-frame view beside its wrist crop) cost nearly as
    much as the first.
    """
    if not views:
        raise ValueError("render_views needs at least one View")
    B, dtype = T_camera_shaft.shape[0], T_camera_shaft.dtype
    Ks = [_check_inputs(T_camera_shaft, joints, v.K, v.height, v.width, softness).to(dtype).expand(B, 3, 3)
          for v in views]
    table = geom_table(instrument, T_camera_shaft.device, dtype)
    if geom_poses is None:
        geom_poses = instrument.forward_kinematics(T_camera_shaft, joints.to(dtype))
    elif geom_poses.shape != (B, len(instrument.geoms), 4, 4):
        raise ValueError(f"geom_poses must be (B, G, 4, 4) = ({B}, {len(instrument.geoms)}, 4, 4), "
                         f"got {tuple(geom_poses.shape)}")
    poses = geom_poses[:, table.order]
    parts = [_view_rays(poses, K, v, table) for K, v in zip(Ks, views)]
    rays, pixel_scale, batch = (_joined([part[i] for part in parts]) for i in range(3))
    winners = _joined_winners([part[3] for part in parts])
    geom_frames = _geom_frames(poses)

    needs_grad = torch.is_grad_enabled() and any(x.requires_grad for x in (T_camera_shaft, joints, *Ks))
    if needs_grad or any(v.winners is not None for v in views):
        near = None if band is None else (winners.distance * pixel_scale).abs() < band
        distance = _recompute_distance(geom_frames, rays, batch, winners, table, near)
    else:
        distance = winners.distance
    traced = [v.shade or v.depth for v in views]
    surface = image = None
    if any(traced):
        only = None if all(traced) else torch.cat([torch.full_like(part[2], t, dtype=torch.bool)
                                                    for part, t in zip(parts, traced)])
        surface, image = _surfaces(geom_frames, rays, batch, winners, table, any(v.shade for v in views), only)
    renderings, start = [], 0
    for v, part, t in zip(views, parts, traced):
        n = B * v.height * v.width
        signed = (distance[start : start + n] * pixel_scale[start : start + n]).reshape(B, v.height, v.width)
        colour = image[start : start + n] if v.shade else rays.new_zeros(n, 3)
        renderings.append(Rendering(
            mask=torch.sigmoid(-signed / softness),
            depth=surface[start : start + n].reshape(B, v.height, v.width) if t else None,
            image=colour.reshape(B, v.height, v.width, 3).permute(0, 3, 1, 2),
            signed_distance=signed,
            winners=part[3],
        ))
        start += n
    return renderings


def _view_rays(poses: Tensor, K: Tensor, view: View, table: GeomTable):
    """One view's camera-frame rays (B*P, 3), pixels per metre at t = 1 (B*P,), batch index (B*P,) and winners."""
    B, P = K.shape[0], view.height * view.width
    K_inv = torch.linalg.inv(K)
    rays = (K_inv @ pixel_grid(view.height, view.width, K)).transpose(1, 2).reshape(B * P, 3)
    focal = 0.5 * (K[:, 0, 0] + K[:, 1, 1])
    winners = view.winners
    if winners is None:
        with torch.no_grad():
            winners = _all_pairs(poses, K_inv, view.height, view.width, table)
    elif winners.geom.shape != (B * P,):
        raise ValueError(f"winners are of {winners.geom.shape[0]} pixels, this rendering has {B * P}")
    batch = torch.arange(B, device=K.device).repeat_interleave(P)
    return rays, focal.repeat_interleave(P) / rays[:, 2], batch, winners


def _joined(tensors: list[Tensor]) -> Tensor:
    return tensors[0] if len(tensors) == 1 else torch.cat(tensors)


def _joined_winners(winners: list[Winners]) -> Winners:
    return Winners(*(_joined([getattr(w, f.name) for w in winners]) for f in fields(Winners)))


def _all_pairs(poses: Tensor, K_inv: Tensor, height: int, width: int, table: GeomTable) -> Winners:
    """Every ray against every geom, without autograd; see Winners."""
    R_t = poses[..., :3, :3].transpose(-1, -2)
    origins = -(R_t @ poses[..., :3, 3:])[..., 0]  # (B, G, 3) camera centre, geom frame
    M = R_t @ K_inv[:, None]  # (B, G, 3, 3): pixel [u, v, 1] -> geom-frame direction
    u = torch.arange(width, device=poses.device, dtype=poses.dtype)
    v = torch.arange(height, device=poses.device, dtype=poses.dtype)[:, None]
    # The direction is affine in (u, v): one full-size add per component.
    dirs = [_affine(M[..., i, :], u, v).flatten(2) for i in range(3)]
    camera = [_affine(K_inv[:, i, :], u, v).flatten(1) for i in range(3)]
    dd = (camera[0].square() + camera[1].square() + camera[2].square())[:, None]  # (B, 1, P)
    sizes = table.size[None, :, :, None]  # (1, G, 3, 1)
    best = None
    for kind, part in table.groups:
        primitive = PRIMITIVES[kind]
        o = tuple(origins[:, part, i, None] for i in range(3))
        d = tuple(dirs[i][:, part] for i in range(3))
        size = tuple(sizes[:, part, i] for i in range(3))
        ts, entry = primitive.trace(o, d, dd, size)
        # Divided by t, the SDF is proportional to pixels (f / z, z = t d_z), so geoms and
        # candidates at different depths compare in the units of the output.
        distance, candidate = _min_candidate([primitive.sdf(along(o, t, d), size).div_(t) for t in ts])
        best = _merge(best, distance, candidate, entry, part.start)
    distance, geom, candidate, first, front = best
    return Winners(
        distance=distance.reshape(-1),
        geom=geom.reshape(-1),
        candidate=candidate.reshape(-1),
        front=front.reshape(-1),
        hit=torch.isfinite(first).reshape(-1),
    )


def _affine(row: Tensor, u: Tensor, v: Tensor) -> Tensor:
    """row . [u, v, 1] over the pixel grid: (..., 3), (W,), (H, 1) -> (..., H, W)."""
    return row[..., 0, None, None] * u + (row[..., 1, None, None] * v + row[..., 2, None, None])


def _min_candidate(values: list[Tensor]) -> tuple[Tensor, Tensor]:
    """Elementwise min over candidates and its index: (B, G_k, P) each."""
    best, which = values[0], torch.zeros_like(values[0], dtype=torch.long)
    for i, value in enumerate(values[1:], start=1):
        better = value < best
        best = torch.where(better, value, best)
        which.masked_fill_(better, i)
    return best, which


def _merge(best, distance: Tensor, candidate: Tensor, entry: Tensor, offset: int):
    """Folds one kind's (B, G_k, P) results into the running per-pixel (B, P) winners."""
    d_min, g = distance.min(1)
    c = candidate.gather(1, g[:, None])[:, 0]
    e_min, f = entry.min(1)
    g, f = g + offset, f + offset
    if best is None:
        return d_min, g, c, e_min, f
    d_best, g_best, c_best, e_best, f_best = best
    closer, nearer = d_min < d_best, e_min < e_best
    return (
        torch.where(closer, d_min, d_best), torch.where(closer, g, g_best), torch.where(closer, c, c_best),
        torch.where(nearer, e_min, e_best), torch.where(nearer, f, f_best),
    )


def _local_rays(geom_frames: Tensor, rays: Tensor, batch: Tensor, pixels: Tensor, geoms: Tensor, table: GeomTable):
    """Rays of the given flat pixels (N,) in the frames of the given sorted geoms (N,);
    `batch` (B*P,) is each pixel's configuration.

    geom_frames: (B*G, 12) rows R_camera_geom (row-major) and the camera centre in the
    geom frame. Returns o, d (geom-frame (x, y, z) tuples), dd = |d|^2, the size tuple,
    the (N, 9) rotations and the (N, 3) camera-frame directions.
    """
    G = table.size.shape[0]
    frame = geom_frames.index_select(0, batch.index_select(0, pixels) * G + geoms)
    ray = rays.index_select(0, pixels)
    R, o = frame[:, :9], frame[:, 9:].unbind(1)
    r = ray.unbind(1)
    # d = R^T ray, written out: batched 3x3 products are slow for tiny matrices.
    d = tuple(R[:, i] * r[0] + R[:, 3 + i] * r[1] + R[:, 6 + i] * r[2] for i in range(3))
    dd = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    return o, d, dd, table.size[geoms].unbind(1), R, ray


def _geom_frames(poses: Tensor) -> Tensor:
    """(B*G, 12): each geom's rotation (row-major) and the camera centre in its frame."""
    R = poses[..., :3, :3]
    origin = -(R.transpose(-1, -2) @ poses[..., :3, 3:])[..., 0]
    return torch.cat([R.flatten(2), origin], dim=2).flatten(0, 1)


def _recompute_distance(geom_frames: Tensor, rays: Tensor, batch: Tensor, winners: Winners, table: GeomTable,
                        near: Tensor | None = None) -> Tensor:
    """(B*P,) signed distance / t of each pixel's winning geom and candidate, with autograd;
    only where `near` (B*P,) bool, if given, the winners' distance elsewhere."""
    pixels_all, values_all = [], []
    kind_of_pixel = table.kind[winners.geom]
    for kind, _ in table.groups:
        primitive = PRIMITIVES[kind]
        chosen = kind_of_pixel == KIND_ORDER.index(kind)
        pixels = torch.nonzero(chosen if near is None else chosen & near)[:, 0]
        o, d, dd, size, _, _ = _local_rays(geom_frames, rays, batch, pixels, winners.geom[pixels], table)
        ts, _ = primitive.trace(o, d, dd, size)
        t = torch.stack(ts, 1).gather(1, winners.candidate[pixels, None])[:, 0]
        values_all.append(primitive.sdf(along(o, t, d), size) / t)
        pixels_all.append(pixels)
    values = torch.cat(values_all)
    base = values.new_zeros(rays.shape[0]) if near is None else winners.distance.to(values.dtype)
    return base.index_copy(0, torch.cat(pixels_all), values)


def _surfaces(geom_frames: Tensor, rays: Tensor, batch: Tensor, winners: Winners, table: GeomTable, shade: bool,
              only: Tensor | None = None):
    """(B*P,) depth and (B*P, 3) colour of each pixel's front-most geom; 0 where none, or not `only` (B*P,) bool."""
    pixels_all, depths, colours = [], [], []
    kind_of_pixel = table.kind[winners.front]
    hit = winners.hit if only is None else winners.hit & only
    for kind, _ in table.groups:
        primitive = PRIMITIVES[kind]
        pixels = torch.nonzero(hit & (kind_of_pixel == KIND_ORDER.index(kind)))[:, 0]
        geoms = winners.front[pixels]
        o, d, dd, size, R, ray = _local_rays(geom_frames, rays, batch, pixels, geoms, table)
        _, t = primitive.trace(o, d, dd, size)
        # With reused winners a ray may have moved off its front geom since: no surface there.
        still = torch.isfinite(t)
        t = torch.where(still, t, torch.ones_like(t))
        depths.append(torch.where(still, t * ray[:, 2], 0.0))
        pixels_all.append(pixels)
        if shade:
            n = primitive.normal(along(o, t, d), size)
            normal = torch.stack([R[:, 3 * i] * n[0] + R[:, 3 * i + 1] * n[1] + R[:, 3 * i + 2] * n[2] for i in range(3)], 1)
            colour = shade_hits(normal, ray, table.rgb[geoms], table.specular[geoms], table.exponent[geoms])
            colours.append(torch.where(still[:, None], colour, 0.0))
    pixels = torch.cat(pixels_all)
    n = rays.shape[0]
    depth = rays.new_zeros(n).index_copy(0, pixels, torch.cat(depths))
    image = rays.new_zeros(n, 3)
    if shade:
        image = image.index_copy(0, pixels, torch.cat(colours))
    return depth, image


def _check_inputs(T_camera_shaft: Tensor, joints: Tensor, K: Tensor, height: int, width: int, softness: float) -> Tensor:
    if T_camera_shaft.ndim != 3 or T_camera_shaft.shape[1:] != (4, 4):
        raise ValueError(f"T_camera_shaft must be (B, 4, 4), got {tuple(T_camera_shaft.shape)}")
    B = T_camera_shaft.shape[0]
    if joints.shape != (B, 3):
        raise ValueError(f"joints must be (B, 3) = (pitch, yaw, jaw) with B={B}, got {tuple(joints.shape)}")
    if K.shape != (3, 3) and K.shape != (B, 3, 3):
        raise ValueError(f"K must be (3, 3) or (B, 3, 3) with B={B}, got {tuple(K.shape)}")
    if height <= 0 or width <= 0:
        raise ValueError(f"height and width must be positive pixels, got {height}x{width}")
    if not softness > 0:
        raise ValueError(f"softness must be > 0 pixels, got {softness}")
    if not T_camera_shaft.is_floating_point():
        raise ValueError(f"T_camera_shaft must be a floating-point tensor, got {T_camera_shaft.dtype}")
    return K.to(T_camera_shaft.device)
