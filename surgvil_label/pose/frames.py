"""Shaft frames from an axis and a roll angle, and the roll of a given frame.

Roll is measured about z_S from the direction perpendicular to both z_S and the camera's
optical axis, so it carries over between frames whose shaft axes differ slightly.
"""

from __future__ import annotations

import math

import numpy as np

OPTICAL_AXIS = np.array([0.0, 0.0, 1.0])


def shaft_frames(origin: np.ndarray, direction: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """T_camera_shaft (N, 4, 4) from origins (N, 3), axis directions (N, 3) and rolls (N,) radians.

    The axis must not be parallel to the optical axis (a shaft seen end-on).
    """
    z = direction / np.linalg.norm(direction, axis=1, keepdims=True)
    x_ref = np.cross(z, OPTICAL_AXIS)
    x_ref /= np.linalg.norm(x_ref, axis=1, keepdims=True)
    y_ref = np.cross(z, x_ref)
    x = np.cos(roll)[:, None] * x_ref + np.sin(roll)[:, None] * y_ref
    T = np.tile(np.eye(4), (len(z), 1, 1))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, np.cross(z, x), z, origin
    return T


def roll_of(T_camera_shaft: np.ndarray) -> np.ndarray:
    """Roll angles (N,) of shaft frames (N, 4, 4), as `shaft_frames` defines them."""
    z, x = T_camera_shaft[:, :3, 2], T_camera_shaft[:, :3, 0]
    x_ref = np.cross(z, OPTICAL_AXIS)
    x_ref /= np.linalg.norm(x_ref, axis=1, keepdims=True)
    y_ref = np.cross(z, x_ref)
    return np.arctan2(np.einsum("ni,ni->n", x, y_ref), np.einsum("ni,ni->n", x, x_ref))


def roll_about_shaft(angles):
    """Rotations (N, 4, 4) about z by angles (N,) radians, a torch tensor: right-multiply to roll a shaft frame."""
    import torch

    c, s = torch.cos(angles), torch.sin(angles)
    R = torch.eye(4, device=angles.device, dtype=angles.dtype).repeat(len(angles), 1, 1)
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1] = c, -s, s, c
    return R


def half_turn_twins(T_camera_shaft, joints):
    """Each pose's half-turn twin (torch tensors (N, 4, 4), (N, 3)): rolled 180 deg about the
    shaft, pitch and yaw negated.

    Its wrist links lie exactly where the pose's do, turned half a turn about the jaw's
    bisector, so the blades swap sides: a straight jaw casts the same silhouette, a curved
    one nearly so. A fit can settle in either, and only shading and the curve tell them apart.
    """
    import torch

    half = roll_about_shaft(torch.full((len(joints),), math.pi, device=joints.device, dtype=joints.dtype))
    return T_camera_shaft @ half, joints * joints.new_tensor([-1.0, -1.0, 1.0])
