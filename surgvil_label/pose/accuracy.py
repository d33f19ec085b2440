"""Pose errors of a fit against ground truth, as the accuracy benchmark and tests report them."""

from __future__ import annotations

import numpy as np

from surgvil_label.instruments.model import HALF_TURN_SYMMETRIC

# An instrument symmetric under a half-turn about its jaw bisector (z_tool), as the needle
# driver is: no image tells the two apart, so its rotation error is taken modulo that turn.
HALF_TURN = np.diag([-1.0, -1.0, 1.0])


def pose_errors(poses: dict, gt: dict) -> dict[str, np.ndarray]:
    """Per-frame errors (metres, degrees) of a poses.json document against a gt.json one."""
    est = _arrays(poses)
    ref = _arrays(gt)
    d = est["origin"] - ref["origin"]
    symmetries = [np.eye(3), HALF_TURN] if gt["instrument"] in HALF_TURN_SYMMETRIC else [np.eye(3)]
    rotations = [np.einsum("nij,jk->nik", ref["R"], S) for S in symmetries]
    rotation = np.min([_geodesic_deg(est["R"], R) for R in rotations], axis=0)
    accel_est, accel_ref = np.diff(est["origin"], 2, axis=0), np.diff(ref["origin"], 2, axis=0)
    return {
        "origin_m": np.linalg.norm(d, axis=1),
        "depth_m": np.abs(d[:, 2]),
        "in_plane_m": np.linalg.norm(d[:, :2], axis=1),
        "rotation_deg": rotation,
        "tip_m": np.linalg.norm(est["tip"] - ref["tip"], axis=1),
        "jaw_deg": np.degrees(np.abs(est["jaw"] - ref["jaw"])),
        "jitter_m": np.linalg.norm(accel_est - accel_ref, axis=1),
    }


def _arrays(doc: dict) -> dict[str, np.ndarray]:
    T = np.array([f["T_camera_tool"] for f in doc["frames"]])
    return {
        "origin": T[:, :3, 3],
        "R": T[:, :3, :3],
        "tip": np.array([f["tip_camera"] for f in doc["frames"]]),
        "jaw": np.array([f["joints"]["jaw"] for f in doc["frames"]]),
    }


def _geodesic_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    trace = np.einsum("nij,nij->n", Ra, Rb)  # trace(Ra^T Rb)
    return np.degrees(np.arccos(np.clip((trace - 1) / 2, -1.0, 1.0)))
