"""A moving endoscope: camera rotations about the optical centre, and scene cuts.

The camera only rotates, so ground truth stays exact: a tool at T_world_tool is at
R_camera_world · T_world_tool, and the background (at any depth) moves by the homography
K R K^-1. The world frame is the shot's first camera frame: R is the identity at frame 0
and again at a cut, where a new shot with its own world starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from surgvil_label.video import Camera

MOTIONS = ("none", "pan", "shake")
# A frame "moved" when the camera turned by more than this since the previous frame. At
# a 60 deg field of view 0.2 deg is 0.3% of the image width (1 px at 320 px, 3 px at
# 960 px): above the tissue's own breathing (< 0.5 px per frame) and sub-pixel noise.
MOVED_DEG = 0.2
PAN_ANGLE_DEG = (3.0, 6.0)  # one sweep; keeps the instruments mostly in view
PAN_SPEED_DEG_S = (9.0, 18.0)  # 0.3-0.6 deg per frame at 30 fps: a brisk re-aim
SHAKE_AMPLITUDE_DEG = (0.4, 1.0)
SHAKE_FREQUENCY_HZ = (3.0, 7.0)  # a bumped or hand-held scope


@dataclass(frozen=True)
class CameraPath:
    """Per frame: R_camera_world (N, 3, 3) and whether the frame starts a new shot (N,)."""

    R_camera_world: np.ndarray
    cut: np.ndarray

    @property
    def step_deg(self) -> np.ndarray:
        """(N,) rotation since the previous frame, degrees; 0 at frame 0 and at cuts."""
        R = self.R_camera_world
        relative = np.einsum("nij,nkj->nik", R[1:], R[:-1])  # R_t R_{t-1}^T
        cos = np.clip((np.trace(relative, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
        steps = np.concatenate([[0.0], np.degrees(np.arccos(cos))])
        steps[self.cut] = 0.0
        return steps

    @property
    def moved(self) -> np.ndarray:
        return self.step_deg > MOVED_DEG

    @property
    def still(self) -> bool:
        """No rotation anywhere: frames are rendered exactly as by a fixed camera."""
        return bool(np.all(self.R_camera_world == np.eye(3)))

    def ground_truth(self) -> list[dict]:
        """gt.json "camera_motion": {"frame", "R_camera_world", "rotation_deg", "moved", "cut"} per frame.

        rotation_deg is the turn since the previous frame (0 at frame 0 and at a cut).
        """
        steps = self.step_deg
        return [{"frame": i, "R_camera_world": R.tolist(), "rotation_deg": float(d), "moved": bool(d > MOVED_DEG),
                 "cut": bool(c)}
                for i, (R, d, c) in enumerate(zip(self.R_camera_world, steps, self.cut))]

    def max_angle(self) -> float:
        """Largest rotation away from the shot's world frame, radians."""
        cos = (np.trace(self.R_camera_world, axis1=1, axis2=2) - 1.0) / 2.0
        return float(np.arccos(np.clip(cos, -1.0, 1.0)).max())


def sample_camera_path(motion: str, n_frames: int, fps: float, rng: np.random.Generator,
                       cut_at: int | None = None) -> CameraPath:
    """A camera path of `n_frames`; deterministic for `rng`. `cut_at` restarts the world."""
    if motion not in MOTIONS:
        raise ValueError(f"camera motion must be one of {', '.join(MOTIONS)}, got {motion!r}")
    rotvecs = np.zeros((n_frames, 3))
    if motion == "pan":
        rotvecs = _pan(n_frames, fps, rng)
    elif motion == "shake":
        rotvecs = _shake(n_frames, fps, rng)
    R = np.stack([cv2.Rodrigues(v)[0] if v.any() else np.eye(3) for v in rotvecs])
    cut = np.zeros(n_frames, bool)
    if cut_at is not None:
        cut[cut_at] = True
        R[cut_at:] = R[cut_at:] @ R[cut_at].T  # the new shot's world is its first camera
        R[cut_at] = np.eye(3)
    return CameraPath(R, cut)


def _slots(n_frames: int) -> list[tuple[int, int]]:
    """One motion episode per ~1.5 s of clip (at least one), each in its own slot of frames."""
    count = max(1, min(4, n_frames // 45))
    edges = np.linspace(0, n_frames, count + 1).round().astype(int)
    return list(zip(edges[:-1], edges[1:]))


def _pan(n_frames: int, fps: float, rng) -> np.ndarray:
    """Rotation vectors (N, 3): holds and constant-speed sweeps, each back towards the start."""
    rotvecs = np.zeros((n_frames, 3))
    current = np.zeros(3)
    heading = rng.uniform(0, 2 * math.pi)
    for k, (a, b) in enumerate(_slots(n_frames)):
        speed = math.radians(rng.uniform(*PAN_SPEED_DEG_S)) / fps  # rad per frame
        angle = math.radians(rng.uniform(*PAN_ANGLE_DEG))
        length = int(np.clip(round(angle / speed), 2, max(2, (b - a) - 3)))
        begin = a + 1 + int(rng.integers(0, max(1, (b - a) - length - 1)))
        direction = heading + (math.pi * k) + rng.uniform(-0.5, 0.5)  # odd sweeps come back
        # Pan and tilt are turns about the camera's y and x axes; a little roll rides along.
        axis = np.array([math.sin(direction), math.cos(direction), rng.uniform(-0.15, 0.15)])
        step = axis / np.linalg.norm(axis) * speed
        for i in range(a, b):
            if begin <= i < begin + length:
                current = current + step
            rotvecs[i] = current
    return rotvecs


def _shake(n_frames: int, fps: float, rng) -> np.ndarray:
    """Rotation vectors (N, 3): bursts of tremor about the rest pose, still in between."""
    rotvecs = np.zeros((n_frames, 3))
    t = np.arange(n_frames) / fps
    for a, b in _slots(n_frames):
        length = int(rng.integers(max(3, (b - a) // 2), max(4, (b - a) - 2)))
        begin = a + int(rng.integers(1, max(2, (b - a) - length)))
        amplitude = math.radians(rng.uniform(*SHAKE_AMPLITUDE_DEG))
        frequency = rng.uniform(*SHAKE_FREQUENCY_HZ, 3)
        phase = rng.uniform(0, 2 * math.pi, 3)
        end = min(begin + length, n_frames)
        # The envelope starts and ends the burst at the rest pose without a jolt.
        envelope = np.sin(math.pi * (np.arange(begin, end) - begin + 1) / (end - begin + 1))
        wave = np.sin(2 * math.pi * frequency * t[begin:end, None] + phase) * envelope[:, None]
        rotvecs[begin:end] = amplitude * wave * np.array([1.0, 1.0, 0.3])  # roll shakes less
    return rotvecs


def background_padding(camera: Camera, path: CameraPath) -> int:
    """Pixels of background to render beyond each border so the turned view stays inside it."""
    if path.still:
        return 0
    return int(math.ceil(max(camera.fx, camera.fy) * math.tan(path.max_angle()) * 1.2)) + 4


def view_background(image: np.ndarray, camera: Camera, R_camera_world: np.ndarray, padding: int) -> np.ndarray:
    """The camera's view (H, W, ...) of a background rendered for the world frame's camera.

    `image` is (H + 2 padding, W + 2 padding, ...): the world-frame view extended by
    `padding` px on each side. A world direction seen at pixel x0 appears at
    x = K R K^-1 x0, so the view samples `image` at K R^T K^-1 x + padding (reflected
    beyond it, should a turn ever exceed the padding).
    """
    K = camera.K
    shift = np.array([[1.0, 0.0, padding], [0.0, 1.0, padding], [0.0, 0.0, 1.0]])
    view_to_image = shift @ K @ np.asarray(R_camera_world, float).T @ np.linalg.inv(K)
    return cv2.warpPerspective(image, view_to_image, (camera.width, camera.height),
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REFLECT)
