"""Ray queries against MuJoCo's primitive geoms, in the geom's own frame.

Every function works on broadcastable tensors and takes vectors as (x, y, z) tuples of
tensors: the all-pairs pass calls them on (B, G, P) tensors (batch x geoms x pixels), the
differentiable pass on (N,) tensors of gathered pixels, so both passes run the same maths.

A ray is `o + t d` in the geom frame (metres); `t` is in units of the camera-frame ray
direction `K^-1 [u, v, 1]`, whose z is 1, so `t` is the camera-frame depth of the point.
`dd = |d|^2` is passed in because it does not depend on the geom (a rotation keeps it).

Each primitive provides
  trace(o, d, dd, size) -> (candidates, entry): a few parameters t along the ray at which
      the SDF is evaluated (the smallest value wins; for a ray that hits, at least one
      candidate lies strictly inside, so the sign is exact), and the t of the ray's entry
      into the solid (inf where it misses);
  sdf(p, size): the signed distance (metres) of points p, negative inside;
  normal(p, size): the outward unit normal at surface points p.
`size` has MuJoCo's meaning per kind; the local z axis is the capsule/cylinder axis.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import torch
from torch import Tensor

Vec = tuple[Tensor, Tensor, Tensor]

# Rays only count in front of the camera; far candidates are capped so that the pixel
# conversion f / z stays finite. Depth units: metres.
T_MIN, T_MAX = 1e-4, 1e3
# Keeps divisions and square roots finite (and their gradients free of 0 * inf) on rays
# exactly parallel to a face or through an axis; far below float32 resolution of the data.
_TINY = 1e-20
_DIR_EPS = 1e-12


class Primitive(NamedTuple):
    trace: Callable[..., tuple[list[Tensor], Tensor]]
    sdf: Callable[[Vec, Vec], Tensor]
    normal: Callable[[Vec, Vec], Vec]


def along(o: Vec, t: Tensor, d: Vec) -> Vec:
    """The points o + t d."""
    return (torch.addcmul(o[0], t, d[0]), torch.addcmul(o[1], t, d[1]), torch.addcmul(o[2], t, d[2]))


def _dot(a: Vec, b: Vec) -> Tensor:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _sqrt(x: Tensor) -> Tensor:
    return (x + _TINY).sqrt()


def _clamp_t(t: Tensor) -> Tensor:
    return t.clamp(T_MIN, T_MAX)


def _entry(hit: Tensor, t: Tensor) -> Tensor:
    return torch.where(hit & (t > T_MIN), t, math.inf)


def _normalised(v: Vec) -> Vec:
    n = _sqrt(_dot(v, v))
    return (v[0] / n, v[1] / n, v[2] / n)


def _slab(o: Tensor, d: Tensor, h: Tensor) -> tuple[Tensor, Tensor]:
    """The t interval in which the ray lies between the planes -h and h of one axis."""
    inv = 1.0 / (d + torch.copysign(d.new_tensor(_DIR_EPS), d))
    ta, tb = (-h - o) * inv, (h - o) * inv
    return torch.minimum(ta, tb), torch.maximum(ta, tb)


def _radial(o: Vec, d: Vec, r: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Closest approach to the local z axis: (t_axis, half width of the t interval inside
    radius r, gap >= 0 where the ray meets the infinite cylinder)."""
    a_raw = d[0] * d[0] + d[1] * d[1]
    a = a_raw + _TINY
    t_axis = -(o[0] * d[0] + o[1] * d[1]) / a
    # |o x d|_z^2 / a is the squared distance to the axis; this form does not cancel.
    cross = o[0] * d[1] - o[1] * d[0]
    gap = r * r * a_raw - cross * cross
    return t_axis, _sqrt(gap.clamp_min(0.0)) / a, gap


def _sphere_interval(o: Vec, d: Vec, dd: Tensor, r: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(t of closest approach to the origin, half width inside radius r, gap > 0 on a hit)."""
    t_c = -_dot(o, d) / dd
    m = along(o, t_c, d)
    gap = r * r - _dot(m, m)
    return t_c, _sqrt(gap.clamp_min(0.0) / dd), gap


# -- sphere: size = (r, -, -) ------------------------------------------------------------

def _sphere_trace(o: Vec, d: Vec, dd: Tensor, size: Vec):
    t_c, half, gap = _sphere_interval(o, d, dd, size[0])
    return [_clamp_t(t_c)], _entry(gap > 0, t_c - half)


def _sphere_sdf(p: Vec, size: Vec) -> Tensor:
    return _sqrt(_dot(p, p)) - size[0]


def _sphere_normal(p: Vec, size: Vec) -> Vec:
    return _normalised(p)


# -- capsule: size = (r, half-length, -) ---------------------------------------------------

def _capsule_trace(o: Vec, d: Vec, dd: Tensor, size: Vec):
    r, h = size[0], size[1]
    od = _dot(o, d)
    # Closest points of the line o + t d and the segment s z, s in [-h, h]: solve the
    # unconstrained pair, clamp s, then re-minimise over t (exact for a convex quadratic).
    t = (o[2] * d[2] - od) / (dd - d[2] * d[2] + _TINY)
    s = torch.minimum(torch.maximum(o[2] + t * d[2], -h), h)
    candidate = _clamp_t((s * d[2] - od) / dd)

    t_axis, half, gap = _radial(o, d, r)
    body = t_axis - half
    body_hit = (gap > 0) & ((o[2] + body * d[2]).abs() <= h)
    entry = _entry(body_hit, body)
    for sign in (1.0, -1.0):
        cap = (o[0], o[1], o[2] - sign * h)
        t_c, half_c, gap_c = _sphere_interval(cap, d, dd, r)
        entry = torch.minimum(entry, _entry(gap_c > 0, t_c - half_c))
    return [candidate], entry


def _capsule_axis_offset(p: Vec, size: Vec) -> Vec:
    h = size[1]
    return (p[0], p[1], p[2] - torch.minimum(torch.maximum(p[2], -h), h))


def _capsule_sdf(p: Vec, size: Vec) -> Tensor:
    q = _capsule_axis_offset(p, size)
    return _sqrt(_dot(q, q)) - size[0]


def _capsule_normal(p: Vec, size: Vec) -> Vec:
    return _normalised(_capsule_axis_offset(p, size))


# -- cylinder (flat caps): size = (r, half-length, -) ---------------------------------------

def _cylinder_trace(o: Vec, d: Vec, dd: Tensor, size: Vec):
    r, h = size[0], size[1]
    a, b = _slab(o[2], d[2], h)
    t_axis, half, gap = _radial(o, d, r)
    lo, hi = torch.maximum(a, t_axis - half), torch.minimum(b, t_axis + half)
    # A hitting ray spends [lo, hi] inside both the slab and the infinite cylinder, so the
    # midpoint is strictly inside; the closest approach to the axis (kept between the cap
    # planes) is exact for rays passing the side.
    cands = [_clamp_t(0.5 * (lo + hi)), _clamp_t(torch.minimum(torch.maximum(t_axis, a), b))]
    return cands, _entry((gap > 0) & (lo <= hi), lo)


def _cylinder_parts(p: Vec, size: Vec) -> tuple[Tensor, Tensor, Tensor]:
    rho = _sqrt(p[0] * p[0] + p[1] * p[1])
    return rho, rho - size[0], p[2].abs() - size[1]


def _cylinder_sdf(p: Vec, size: Vec) -> Tensor:
    _, q_r, q_z = _cylinder_parts(p, size)
    outside = _sqrt(q_r.clamp_min(0.0).square() + q_z.clamp_min(0.0).square())
    return outside + torch.maximum(q_r, q_z).clamp_max(0.0)


def _cylinder_normal(p: Vec, size: Vec) -> Vec:
    rho, q_r, q_z = _cylinder_parts(p, size)
    cap = q_z > q_r
    zero = torch.zeros_like(rho)
    return (
        torch.where(cap, zero, p[0] / rho),
        torch.where(cap, zero, p[1] / rho),
        torch.where(cap, torch.sign(p[2]), zero),
    )


# -- box: size = half-sizes ------------------------------------------------------------

def _box_trace(o: Vec, d: Vec, dd: Tensor, size: Vec):
    slabs = [_slab(o[i], d[i], size[i]) for i in range(3)]
    near = torch.maximum(torch.maximum(slabs[0][0], slabs[1][0]), slabs[2][0])
    far = torch.minimum(torch.minimum(slabs[0][1], slabs[1][1]), slabs[2][1])
    # The slab-interval midpoint is inside whenever the ray hits; for a miss it sits in
    # the gap between the last entry and the first exit, near the closest edge.
    cands = [_clamp_t(0.5 * (near + far)), _clamp_t(-_dot(o, d) / dd)]
    return cands, _entry(near <= far, near)


def _box_excess(p: Vec, size: Vec) -> Vec:
    return (p[0].abs() - size[0], p[1].abs() - size[1], p[2].abs() - size[2])


def _box_sdf(p: Vec, size: Vec) -> Tensor:
    q = _box_excess(p, size)
    outside = _sqrt(q[0].clamp_min(0.0).square() + q[1].clamp_min(0.0).square() + q[2].clamp_min(0.0).square())
    return outside + torch.maximum(torch.maximum(q[0], q[1]), q[2]).clamp_max(0.0)


def _box_normal(p: Vec, size: Vec) -> Vec:
    face = torch.stack(_box_excess(p, size), dim=-1).argmax(dim=-1)
    zero = torch.zeros_like(p[0])
    return tuple(torch.where(face == i, torch.sign(p[i]), zero) for i in range(3))


# -- ellipsoid: size = radii ----------------------------------------------------------

def _ellipsoid_trace(o: Vec, d: Vec, dd: Tensor, size: Vec):
    # In coordinates scaled by 1 / radii the ellipsoid is the unit sphere; the closest
    # approach there minimises |p / r|, which is < 1 exactly on hitting rays.
    o_s = (o[0] / size[0], o[1] / size[1], o[2] / size[2])
    d_s = (d[0] / size[0], d[1] / size[1], d[2] / size[2])
    t_c, half, gap = _sphere_interval(o_s, d_s, _dot(d_s, d_s), torch.ones_like(size[0]))
    return [_clamp_t(t_c)], _entry(gap > 0, t_c - half)


def _ellipsoid_sdf(p: Vec, size: Vec) -> Tensor:
    # No closed form exists; k0 (k0 - 1) / k1 is exact on the surface with a unit
    # gradient there (so silhouettes are exact and equally soft), and has the exact sign.
    k0 = _sqrt(sum((p[i] / size[i]).square() for i in range(3)))
    k1 = _sqrt(sum((p[i] / size[i].square()).square() for i in range(3)))
    return k0 * (k0 - 1.0) / k1


def _ellipsoid_normal(p: Vec, size: Vec) -> Vec:
    return _normalised(tuple(p[i] / size[i].square() for i in range(3)))


PRIMITIVES: dict[str, Primitive] = {
    "sphere": Primitive(_sphere_trace, _sphere_sdf, _sphere_normal),
    "capsule": Primitive(_capsule_trace, _capsule_sdf, _capsule_normal),
    "cylinder": Primitive(_cylinder_trace, _cylinder_sdf, _cylinder_normal),
    "box": Primitive(_box_trace, _box_sdf, _box_normal),
    "ellipsoid": Primitive(_ellipsoid_trace, _ellipsoid_sdf, _ellipsoid_normal),
}
