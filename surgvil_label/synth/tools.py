"""Several instruments in one episode: the primary one and extras that cross it.

Each instrument is rendered by its own MuJoCo scene (its own MJCF, lit by its own scope
light) and the renders are composited per pixel by depth, so an instrument in front
hides the one behind exactly as a single scene would (the renders are not antialiased).
Extra instruments come in through their own ports, spread around the view, and each is
steered through the wrist of an earlier instrument at another depth at some time, so
crossings and occlusions happen in every episode rather than by chance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from surgvil_label.instruments import Instrument, available_instruments
from surgvil_label.synth.scene import TOOL, SceneRenderer
from surgvil_label.synth.trajectory import Trajectory, TrajectoryConfig, sample_trajectory
from surgvil_label.video import Camera

MAX_TOOLS = 3
CROSSING_DEPTH = (0.015, 0.035)  # m between crossing wrists: more than a shaft diameter (8.3 mm)


def sample_extra_instruments(n_extra: int, rng: np.random.Generator) -> list[str]:
    """Instrument names of the extra tools, each kind equally likely."""
    names = sorted(available_instruments())
    return [names[int(rng.integers(0, len(names)))] for _ in range(n_extra)]


def sample_tool_trajectories(instruments: list[Instrument], camera: Camera, n_frames: int, fps: float,
                             primary_rng: np.random.Generator, extra_rng: np.random.Generator,
                             config: TrajectoryConfig = TrajectoryConfig()) -> list[Trajectory]:
    """One trajectory per instrument (world frame = the shot's first camera frame).

    The primary's is drawn from `primary_rng` exactly as a single-tool episode draws it.
    Extra tool k crosses an earlier tool near k / n of the clip: its wrist passes through
    the same pixel as that tool's wrist, 1.5-3.5 cm nearer or farther.
    """
    primary = sample_trajectory(instruments[0], camera, n_frames, fps, primary_rng, config)
    trajectories = [primary]
    base_angle = math.atan2(primary.port_camera[1], primary.port_camera[0])
    n = len(instruments)
    for k in range(1, n):
        partner = trajectories[int(extra_rng.integers(0, k))]
        fraction = np.clip(k / n + extra_rng.uniform(-0.1, 0.1), 0.2, 0.8)
        i_cross = int(round(fraction * (n_frames - 1)))
        point = _crossing_point(partner.T_camera_shaft[i_cross, :3, 3], extra_rng, config)
        angle = base_angle + 2 * math.pi * k / n + extra_rng.uniform(-0.4, 0.4)  # ports spread around
        try:
            trajectory = sample_trajectory(instruments[k], camera, n_frames, fps, extra_rng, config,
                                           via=(i_cross / fps, point), port_angle=angle)
        except RuntimeError:  # the forced crossing pushed the tip out of view every time
            trajectory = sample_trajectory(instruments[k], camera, n_frames, fps, extra_rng, config, port_angle=angle)
        trajectories.append(trajectory)
    return trajectories


def _crossing_point(wrist: np.ndarray, rng, config: TrajectoryConfig) -> np.ndarray:
    """A point on the ray through `wrist` (3,), nearer or farther by CROSSING_DEPTH."""
    low, high = config.wrist_depth
    offset = rng.uniform(*CROSSING_DEPTH) * (1 if rng.random() < 0.5 else -1)
    z = wrist[2] + offset
    if not low <= z <= high:
        z = wrist[2] - offset
    return wrist * float(np.clip(z, low, high)) / wrist[2]


def concatenate(before: Trajectory, after: Trajectory, at: int) -> Trajectory:
    """Frames [0, at) of `before`, then `after` from its first frame (a scene cut at `at`)."""
    n = len(before.joints)
    T = np.concatenate([before.T_camera_shaft[:at], after.T_camera_shaft[: n - at]])
    joints = np.concatenate([before.joints[:at], after.joints[: n - at]])
    return Trajectory(T, joints, before.fps, before.port_camera)


@dataclass(frozen=True)
class ToolFrame:
    """One composited frame: RGB uint8 (H, W, 3) on black, labels (H, W) 0/1/2,
    instances (H, W) uint8 (k = tool k, 1-based, where it is the front surface) and
    owner (H, W) int (0-based tool whose render shows at the pixel, the needle
    counting with the primary; -1 where none)."""

    rgb: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    owner: np.ndarray


class ToolScenes:
    """The MuJoCo scenes of an episode's instruments, rendered and composited together."""

    def __init__(self, instruments: list[Instrument], camera: Camera, looks, needle=None):
        self._scenes = []
        try:
            for k, (instrument, look) in enumerate(zip(instruments, looks)):
                self._scenes.append(SceneRenderer(instrument, camera, look, needle if k == 0 else None))
        except BaseException:
            self.close()
            raise

    def rotate_camera(self, R_camera_world: np.ndarray) -> None:
        for scene in self._scenes:
            scene.rotate_camera(R_camera_world)

    def render(self, configurations: list[tuple[np.ndarray, np.ndarray]]) -> ToolFrame:
        """`configurations`: (T_world_shaft (4, 4), joints (3,)) per instrument."""
        if len(self._scenes) == 1:  # no depth pass: the single-tool frames stay as they were
            rgb, labels = self._scenes[0].render(*configurations[0])
            owner = np.where(labels > 0, 0, -1)
            return ToolFrame(rgb, labels, (labels == TOOL).astype(np.uint8), owner)
        renders = [scene.render_with_depth(T, joints) for scene, (T, joints) in zip(self._scenes, configurations)]
        depth = np.stack([d for _, _, d in renders])
        front = np.argmin(depth, axis=0)
        seen = np.isfinite(np.min(depth, axis=0))
        rows, cols = np.indices(front.shape)
        rgb = np.stack([r for r, _, _ in renders])[front, rows, cols]
        labels = np.where(seen, np.stack([lab for _, lab, _ in renders])[front, rows, cols], 0).astype(np.uint8)
        owner = np.where(seen, front, -1)
        instances = np.where(labels == TOOL, front + 1, 0).astype(np.uint8)
        return ToolFrame(rgb, labels, instances, owner)

    def close(self) -> None:
        for scene in self._scenes:
            scene.close()

    def __enter__(self) -> ToolScenes:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
