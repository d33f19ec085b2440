"""A curved suture needle (3/8 circle) with its thread, lying on the tissue.

Both are chains of thin capsules in the camera frame. The needle's ground truth is the
midpoint of its arc and the arc's tangent there, projected to pixels: what the needle
stage of the pipeline recovers from the first frame's mask.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from surgvil_label.video import Camera

ARC_ANGLE = 0.75 * math.pi  # 3/8 of a circle
CHORD = 0.017  # metres
NEEDLE_RADIUS = 0.0004  # wire radius
THREAD_RADIUS = 0.00016
THREAD_SEGMENT = 0.002


@dataclass(frozen=True)
class Needle:
    """Polylines in the camera frame (metres) and the needle's ground-truth pose."""

    arc: np.ndarray  # (M, 3) along the needle, swaged end last
    thread: np.ndarray  # (K, 3) from the swaged end along the tissue
    center: np.ndarray  # (3,) midpoint of the arc
    tangent: np.ndarray  # (3,) unit tangent of the arc at the midpoint
    needle_rgba: tuple[float, float, float, float]
    thread_rgba: tuple[float, float, float, float]

    def ground_truth(self, camera: Camera) -> dict:
        """Centre (px) and unit tangent (px) in the first frame, as `gt.json` records them."""
        center_px, ahead_px = camera.project(np.stack([self.center, self.center + 1e-4 * self.tangent]))
        tangent_px = (ahead_px - center_px) / np.linalg.norm(ahead_px - center_px)
        return {
            "center_px": center_px.round(3).tolist(),
            "tangent_px": tangent_px.round(6).tolist(),
            "center_camera": self.center.round(6).tolist(),
            "tangent_camera": self.tangent.round(6).tolist(),
            "chord_m": CHORD,
        }


def sample_needle(camera: Camera, rng: np.random.Generator, depth: tuple[float, float] = (0.10, 0.16)) -> Needle:
    """A needle whose midpoint projects into the inner part of the image."""
    u = rng.uniform(0.25, 0.75) * camera.width
    v = rng.uniform(0.25, 0.75) * camera.height
    z = rng.uniform(*depth)
    center = np.array([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z])
    e1, e2 = _tissue_plane(rng)
    radius = CHORD / (2 * math.sin(ARC_ANGLE / 2))
    heading = rng.uniform(0, 2 * math.pi)
    radial = math.cos(heading) * e1 + math.sin(heading) * e2  # from the circle's centre to the midpoint
    along = np.cross(np.cross(e1, e2), radial)
    angles = np.linspace(-ARC_ANGLE / 2, ARC_ANGLE / 2, 16)
    circle_center = center - radius * radial
    arc = circle_center + radius * (np.cos(angles)[:, None] * radial + np.sin(angles)[:, None] * along)
    end_tangent = along * math.cos(ARC_ANGLE / 2) - radial * math.sin(ARC_ANGLE / 2)
    thread = _thread(arc[-1], end_tangent, e1, e2, rng)
    colour = tuple(rng.choice([(0.45, 0.2, 0.6, 1.0), (0.15, 0.3, 0.75, 1.0), (0.1, 0.55, 0.35, 1.0)]))
    return Needle(arc, thread, center, along, (0.78, 0.78, 0.8, 1.0), colour)


def _tissue_plane(rng) -> tuple[np.ndarray, np.ndarray]:
    """Two orthonormal in-plane axes of a tissue surface facing the camera within ~35 deg."""
    tilt, azimuth = rng.uniform(0, math.radians(35)), rng.uniform(0, 2 * math.pi)
    normal = np.array([math.sin(tilt) * math.cos(azimuth), math.sin(tilt) * math.sin(azimuth), -math.cos(tilt)])
    e1 = np.cross(normal, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def _thread(start, direction, e1, e2, rng) -> np.ndarray:
    """A slack thread: a slowly turning walk in the tissue plane, 4-8 cm long."""
    heading = math.atan2(direction @ e2, direction @ e1)
    points = [start]
    for _ in range(int(rng.uniform(0.04, 0.08) / THREAD_SEGMENT)):
        heading += rng.normal(0.0, 0.12)
        points.append(points[-1] + THREAD_SEGMENT * (math.cos(heading) * e1 + math.sin(heading) * e2))
    return np.array(points)
