"""gt.json of a synthetic episode: the `poses.json` schema plus every tool and the camera.

    {"instrument", "fps", "camera": {intrinsics}, "frames": [...primary tool...], "needle",
     "tools": [{"instrument": "lnd", "frames": [...]}, ...],      # tools[0] is the primary
     "camera_motion": [{"frame", "R_camera_world", "rotation_deg", "moved", "cut"}, ...],
     "synthetic": {...}}

"camera" stays the intrinsics, as in poses.json; the per-frame rotations sit under
"camera_motion", with the keys that `surgvil_label.video.motion` estimates.
"""

from __future__ import annotations

import numpy as np

import surgvil_label
from surgvil_label.synth.camera_path import CameraPath
from surgvil_label.synth.trajectory import Trajectory
from surgvil_label.video import Camera


def camera_frame_shafts(trajectory: Trajectory, path: CameraPath) -> np.ndarray:
    """T_camera_shaft (N, 4, 4): the world-frame trajectory seen by the turning camera."""
    if path.still:  # no arithmetic at all, so fixed-camera episodes keep their exact numbers
        return trajectory.T_camera_shaft
    T = trajectory.T_camera_shaft.copy()
    T[:, :3, :] = np.einsum("nij,njk->nik", path.R_camera_world, trajectory.T_camera_shaft[:, :3, :])
    return T


def tool_frames(instrument, camera: Camera, trajectory: Trajectory, path: CameraPath) -> list[dict]:
    """Per-frame ground truth of one tool in the `poses.json` frame schema (camera frame)."""
    import torch

    T_camera_shaft = camera_frame_shafts(trajectory, path)
    T_shaft = torch.from_numpy(T_camera_shaft)
    joints = torch.from_numpy(trajectory.joints)
    T_tool = instrument.tool_pose(T_shaft, joints).numpy()
    tips = instrument.tip_camera(T_shaft, joints).numpy()
    tips_px = camera.project(tips)
    return [
        {
            "index": i,
            "T_camera_tool": T_tool[i].tolist(),
            "T_camera_shaft": T_camera_shaft[i].tolist(),
            "joints": dict(zip(("pitch", "yaw", "jaw"), trajectory.joints[i].tolist())),
            "tip_camera": tips[i].tolist(),
            "tip_px": tips_px[i].tolist(),
            "quality": None,  # ground truth: no fit to grade
        }
        for i in range(len(trajectory.joints))
    ]


def ground_truth(instruments, camera: Camera, trajectories: list[Trajectory], path: CameraPath, needle,
                 config, occluded: bool) -> dict:
    """The whole gt.json document; "frames" and "instrument" are the primary tool's."""
    tools = [{"instrument": instrument.name, "frames": tool_frames(instrument, camera, trajectory, path)}
             for instrument, trajectory in zip(instruments, trajectories)]
    return {
        "instrument": instruments[0].name,
        "fps": config.fps,
        "camera": camera.to_dict(),
        "frames": tools[0]["frames"],
        "needle": needle.ground_truth(camera) if needle is not None else None,
        "tools": tools,
        "camera_motion": path.ground_truth(),
        "synthetic": {
            "generator": f"surgvil-label {surgvil_label.__version__}",
            "seed": config.seed,
            "port_camera": trajectories[0].port_camera.tolist(),
            "border_occlusion": occluded,
            "tools": len(instruments),
            "motion": config.camera_motion,
            "cut_at": config.cut_at,
        },
    }
