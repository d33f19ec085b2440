"""Surgeon-like instrument trajectories: smooth reaches between waypoints through a port.

The shaft pivots about a remote centre of motion (the port) that lies outside the view,
so the shaft always enters the image from a border. The wrist visits random waypoints
in front of the camera at 1-3 cm/s, with occasional fast moves and pauses, while roll,
pitch, yaw and the jaw drift between waypoints of their own. Interpolation is monotone
cubic (PCHIP): smooth, and it never overshoots a waypoint, so limits hold between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

from surgvil_label.instruments import Instrument
from surgvil_label.pose.frames import shaft_frames
from surgvil_label.video import Camera

MAX_ATTEMPTS = 50


@dataclass(frozen=True)
class TrajectoryConfig:
    """Ranges of the sampled motion (metres, seconds, radians)."""

    wrist_depth: tuple[float, float] = (0.06, 0.14)
    speed: tuple[float, float] = (0.012, 0.03)  # per reach; PCHIP eases in and out
    fast_move_probability: float = 0.1
    fast_speed: tuple[float, float] = (0.05, 0.08)
    pause_probability: float = 0.1
    max_wrist_angle: float = math.radians(70)
    wrist_angle_std: float = math.radians(30)
    roll_step_std: float = math.radians(45)
    port_distance: tuple[float, float] = (0.10, 0.16)  # lateral, from the optical axis
    image_margin: float = 0.1  # fraction of the image kept clear around the tool tip

    def __post_init__(self):
        for name in ("wrist_depth", "speed", "fast_speed", "port_distance"):
            low, high = getattr(self, name)
            if not 0 < low <= high:
                raise ValueError(f"TrajectoryConfig.{name} must be 0 < low <= high, got {(low, high)}")
        if not 0 <= self.image_margin < 0.5:
            raise ValueError(f"TrajectoryConfig.image_margin must be in [0, 0.5), got {self.image_margin}")


@dataclass(frozen=True)
class Trajectory:
    """Per-frame configuration: T_camera_shaft (N, 4, 4) and joints (N, 3) = pitch, yaw, jaw."""

    T_camera_shaft: np.ndarray
    joints: np.ndarray
    fps: float
    port_camera: np.ndarray  # (3,) remote centre of motion in the camera frame


def sample_trajectory(
    instrument: Instrument,
    camera: Camera,
    n_frames: int,
    fps: float,
    rng: np.random.Generator,
    config: TrajectoryConfig = TrajectoryConfig(),
    *,
    via: tuple[float, np.ndarray] | None = None,
    port_angle: float | None = None,
) -> Trajectory:
    """A trajectory whose tool tip stays in view in every frame; deterministic for `rng`.

    `via` = (time s, wrist point (3,) camera frame, metres) forces the wrist through that
    point at that time (how extra instruments are made to cross another one);
    `port_angle` (radians, about the optical axis) places the port on a chosen side.
    Without them the draws are those of earlier versions, so old seeds give old episodes.
    """
    for _ in range(MAX_ATTEMPTS):
        trajectory = _sample_once(instrument, camera, n_frames, fps, rng, config, via, port_angle)
        if _tip_in_view(instrument, camera, trajectory, config.image_margin / 2):
            return trajectory
    raise RuntimeError(f"no trajectory kept the tip in view after {MAX_ATTEMPTS} tries; lower image_margin")


def _sample_once(instrument, camera, n_frames, fps, rng, config, via=None, port_angle=None) -> Trajectory:
    duration = n_frames / fps
    times, wrists = _wrist_waypoints(camera, duration, rng, config)
    if via is not None:
        times, wrists = _insert_waypoint(times, wrists, *via)
    knots = len(times)
    pitch_yaw = np.clip(rng.normal(0.0, config.wrist_angle_std, (knots, 2)), -config.max_wrist_angle, config.max_wrist_angle)
    roll = rng.uniform(-math.pi, math.pi) + np.cumsum(rng.normal(0.0, config.roll_step_std, knots))
    jaw = _jaw_waypoints(instrument.joint_limits["jaw"], knots, rng)
    t = np.arange(n_frames) / fps
    wrist = PchipInterpolator(times, wrists)(t)
    joints = np.column_stack([PchipInterpolator(times, pitch_yaw)(t), PchipInterpolator(times, jaw)(t)])
    port = _port(rng, config, port_angle)
    T = shaft_frames(wrist, wrist - port, PchipInterpolator(times, roll)(t))
    return Trajectory(T, instrument.clamp_joints(joints), fps, port)


def _wrist_waypoints(camera, duration, rng, config) -> tuple[np.ndarray, np.ndarray]:
    """Knot times (K,) and wrist positions (K, 3) covering [0, duration]."""
    times, points = [0.0], [_random_wrist(camera, rng, config)]
    while times[-1] < duration:
        if rng.random() < config.pause_probability:
            times.append(times[-1] + rng.uniform(0.3, 1.0))
            points.append(points[-1])
            continue
        target = _random_wrist(camera, rng, config)
        fast = rng.random() < config.fast_move_probability
        speed = rng.uniform(*(config.fast_speed if fast else config.speed))
        times.append(times[-1] + max(np.linalg.norm(target - points[-1]) / speed, 0.25))
        points.append(target)
    return np.array(times), np.array(points)


def _random_wrist(camera: Camera, rng, config) -> np.ndarray:
    """A wrist point whose projection lies inside the image's inner region."""
    m = 2 * config.image_margin
    u = rng.uniform(m, 1 - m) * camera.width
    v = rng.uniform(m, 1 - m) * camera.height
    z = rng.uniform(*config.wrist_depth)
    return np.array([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z])


def _jaw_waypoints(limits: tuple[float, float], knots: int, rng) -> np.ndarray:
    """Alternating open and (nearly) closed jaw, each held for one or more knots."""
    low, high = limits
    is_open = rng.random() < 0.5
    values = []
    for _ in range(knots):
        if rng.random() < 0.6:
            is_open = not is_open
        fraction = rng.uniform(0.35, 0.95) if is_open else rng.uniform(0.0, 0.08)
        values.append(low + fraction * (high - low))
    return np.array(values)


def _insert_waypoint(times, points, t, point, clearance: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Adds the knot (t, point); interior knots closer than `clearance` s go, so the
    reach into the forced point stays as smooth as the others. An end knot that close
    takes the point's place instead of dashing to it (a short clip's crossing comes early)."""
    keep = np.abs(times - t) >= clearance
    for end in (0, -1):
        if not keep[end]:
            points = points.copy()
            points[end] = point
    keep[0] = keep[-1] = True
    times, points = np.append(times[keep], t), np.vstack([points[keep], point])
    order = np.argsort(times, kind="stable")
    times, points = times[order], points[order]
    unique = np.concatenate([[True], np.diff(times) > 1e-6])  # PCHIP needs increasing knots
    return times[unique], points[unique]


def _port(rng, config, angle: float | None = None) -> np.ndarray:
    drawn = rng.uniform(0, 2 * math.pi)
    angle = drawn if angle is None else angle
    r = rng.uniform(*config.port_distance)
    return np.array([r * math.cos(angle), r * math.sin(angle), rng.uniform(-0.04, 0.0)])


def _tip_in_view(instrument, camera, trajectory, margin: float) -> bool:
    import torch

    tips = instrument.tip_camera(torch.from_numpy(trajectory.T_camera_shaft), torch.from_numpy(trajectory.joints)).numpy()
    if (tips[:, 2] < 0.03).any():
        return False
    uv = camera.project(tips)
    inside_u = (uv[:, 0] > margin * camera.width) & (uv[:, 0] < (1 - margin) * camera.width)
    inside_v = (uv[:, 1] > margin * camera.height) & (uv[:, 1] < (1 - margin) * camera.height)
    return bool((inside_u & inside_v).all())
