"""Shading of surface hits under a light at the camera centre (the endoscope's own light)."""

from __future__ import annotations

from torch import Tensor

# A mild ambient term keeps faces seen edge-on from going black, as the scene's headlight
# ambient (0.15) does in MuJoCo; diffuse + ambient = 1 at normal incidence.
AMBIENT, DIFFUSE, SPECULAR = 0.15, 0.85, 0.6


def shade_hits(normal: Tensor, ray: Tensor, rgb: Tensor, specular: Tensor, exponent: Tensor) -> Tensor:
    """Lambert + Blinn-Phong colour (N, 3) in [0, 1].

    Args:
        normal: (N, 3) outward unit normals, camera frame.
        ray: (N, 3) camera-frame directions from the camera centre to the hit points.
        rgb: (N, 3) material colour; specular: (N,) MuJoCo specular; exponent: (N,) Phong
            exponent (128 x MuJoCo shininess).

    Light and viewer both sit at the camera centre, so the half vector is the direction
    to the camera and the specular term is (n . l)^exponent.
    """
    to_camera = -ray / ray.norm(dim=1, keepdim=True)
    cos = (normal * to_camera).sum(1).clamp(0.0, 1.0)
    diffuse = rgb * (AMBIENT + DIFFUSE * cos[:, None])
    highlight = SPECULAR * specular * cos.pow(exponent)
    return (diffuse + highlight[:, None]).clamp(0.0, 1.0)
