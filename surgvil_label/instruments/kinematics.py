"""Torch forward kinematics of an Instrument: differentiable, batched, on the input's device."""

from __future__ import annotations

import numpy as np
import torch

from surgvil_label.instruments.model import Instrument


def link_poses(instrument: Instrument, T_camera_shaft: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """Poses of every link in the camera frame.

    Args:
        T_camera_shaft: (B, 4, 4) shaft frame in the camera frame (OpenCV), metres.
        joints: (B, 3) pitch, yaw, jaw in radians.
    Returns:
        (B, L, 4, 4) in the order of `instrument.links`, same device and dtype.
    """
    _check_inputs(T_camera_shaft, joints)
    consts = _constants(instrument, T_camera_shaft.device, T_camera_shaft.dtype)
    angles = joints.to(T_camera_shaft.dtype) @ consts["gains"].T  # (B, L)
    poses: list[torch.Tensor] = []
    for i, link in enumerate(instrument.links):
        if link.parent < 0:
            poses.append(T_camera_shaft)
            continue
        T = poses[link.parent] @ consts["T_parent_link"][i]
        if link.hinge_axis is not None:
            T = T @ _hinge(consts["skew"][i], consts["hinge_point"][i], angles[:, i])
        poses.append(T)
    return torch.stack(poses, dim=1)


def geom_poses(instrument: Instrument, T_camera_shaft: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
    """Poses of every geom in the camera frame: (B, 4, 4), (B, 3) -> (B, G, 4, 4)."""
    return geoms_of_links(instrument, link_poses(instrument, T_camera_shaft, joints))


def geoms_of_links(instrument: Instrument, links: torch.Tensor) -> torch.Tensor:
    """Poses of every geom from those of the links (B, L, 4, 4) -> (B, G, 4, 4)."""
    consts = _constants(instrument, links.device, links.dtype)
    return links[:, consts["geom_link"]] @ consts["T_link_geom"]


def _hinge(skew: torch.Tensor, point: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) rotation by `angle` (B,) about a fixed unit axis through `point`.

    The axis is a constant, so Rodrigues' closed form is exact and smooth at zero; a general
    axis-angle map (kornia's) would need a small-angle branch for the same result.
    """
    s, c = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    eye = torch.eye(3, device=angle.device, dtype=angle.dtype)
    R = eye + s * skew + (1.0 - c) * (skew @ skew)
    t = point - R @ point
    top = torch.cat([R, t[..., None]], dim=2)
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], device=angle.device, dtype=angle.dtype).expand(len(angle), 1, 4)
    return torch.cat([top, bottom], dim=1)


def _constants(instrument: Instrument, device: torch.device, dtype: torch.dtype) -> dict[str, torch.Tensor]:
    """The tree's fixed arrays as tensors, built once per device and dtype."""
    key = (str(device), dtype)
    if key not in instrument._constants:
        def tensor(arrays):
            return torch.as_tensor(np.stack(arrays), device=device, dtype=dtype)

        axes = [link.hinge_axis if link.hinge_axis is not None else (0.0, 0.0, 0.0) for link in instrument.links]
        instrument._constants[key] = {
            "T_parent_link": tensor([link.T_parent_link for link in instrument.links]),
            "gains": tensor([link.hinge_gain for link in instrument.links]),
            "skew": torch.stack([_skew(torch.as_tensor(a, device=device, dtype=dtype)) for a in axes]),
            "hinge_point": tensor([link.hinge_point for link in instrument.links]),
            "geom_link": torch.as_tensor([g.link for g in instrument.geoms], device=device),
            "T_link_geom": tensor([g.T_link_geom for g in instrument.geoms]),
        }
    return instrument._constants[key]


def _skew(v: torch.Tensor) -> torch.Tensor:
    zero = torch.zeros((), device=v.device, dtype=v.dtype)
    return torch.stack([
        torch.stack([zero, -v[2], v[1]]),
        torch.stack([v[2], zero, -v[0]]),
        torch.stack([-v[1], v[0], zero]),
    ])


def _check_inputs(T_camera_shaft: torch.Tensor, joints: torch.Tensor) -> None:
    if T_camera_shaft.ndim != 3 or T_camera_shaft.shape[1:] != (4, 4):
        raise ValueError(f"T_camera_shaft must be (B, 4, 4), got {tuple(T_camera_shaft.shape)}")
    if joints.shape != (T_camera_shaft.shape[0], 3):
        raise ValueError(f"joints must be (B, 3) = (pitch, yaw, jaw) with B={T_camera_shaft.shape[0]}, got {tuple(joints.shape)}")
