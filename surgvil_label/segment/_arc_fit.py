"""Circles and ellipses through pixel sets: three-point circles, RANSAC, least squares."""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class Circle:
    """Centre (cx, cy) and radius r, pixels."""

    cx: float
    cy: float
    r: float

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (N,) of points (N, 2) x/y from the circle."""
        return np.abs(np.hypot(points[:, 0] - self.cx, points[:, 1] - self.cy) - self.r)

    def angle(self, points: np.ndarray) -> np.ndarray:
        """Angles (N,) of points (N, 2) about the centre, radians in (-pi, pi]."""
        return np.arctan2(points[:, 1] - self.cy, points[:, 0] - self.cx)

    def point(self, angle: float) -> np.ndarray:
        return np.array([self.cx + self.r * math.cos(angle), self.cy + self.r * math.sin(angle)])

    def tangent(self, angle: float) -> np.ndarray:
        """Unit tangent at `angle`, pointing the way the angle increases."""
        return np.array([-math.sin(angle), math.cos(angle)])


def fit_circle_ransac(points: np.ndarray, tol: float, min_inliers: int,
                      iterations: int = 300) -> tuple[Circle, np.ndarray] | None:
    """The circle through the most points (N, 2) within `tol` px, refined on them, and its inlier mask.

    RANSAC, so that pieces off the arc (thread knots, crossings) do not pull the fit.
    Seeded: the same points give the same circle.
    """
    if len(points) < max(min_inliers, 3):
        return None
    rng = np.random.default_rng(0)
    best, best_count = None, 0
    for _ in range(iterations):
        circle = circle_through(points[rng.choice(len(points), 3, replace=False)])
        if circle is None:
            continue
        count = int((circle.distance(points) <= tol).sum())
        if count > best_count:
            best, best_count = circle, count
    if best is None:
        return None
    for _ in range(2):
        best = least_squares_circle(points[best.distance(points) <= tol], best)
    inliers = best.distance(points) <= tol
    return (best, inliers) if inliers.sum() >= min_inliers else None


def circle_through(p: np.ndarray) -> Circle | None:
    """The circle through three points (3, 2), or None when they are (nearly) collinear."""
    (x1, y1), (x2, y2), (x3, y3) = p
    d = 2.0 * (x1 * (y2 - y3) + x2 * (y3 - y1) + x3 * (y1 - y2))
    if abs(d) < 1e-6:
        return None
    s1, s2, s3 = x1 * x1 + y1 * y1, x2 * x2 + y2 * y2, x3 * x3 + y3 * y3
    cx = (s1 * (y2 - y3) + s2 * (y3 - y1) + s3 * (y1 - y2)) / d
    cy = (s1 * (x3 - x2) + s2 * (x1 - x3) + s3 * (x2 - x1)) / d
    return Circle(cx, cy, math.hypot(x1 - cx, y1 - cy))


def least_squares_circle(points: np.ndarray, start: Circle, steps: int = 10) -> Circle:
    """Geometric least squares (Gauss-Newton on the distance to the circle) from `start`.

    The algebraic (Kasa) fit shrinks the radius on a partial arc; the geometric one does not.
    """
    c = np.array([start.cx, start.cy, start.r])
    for _ in range(steps):
        dx, dy = points[:, 0] - c[0], points[:, 1] - c[1]
        rho = np.maximum(np.hypot(dx, dy), 1e-9)
        jacobian = np.stack([-dx / rho, -dy / rho, -np.ones_like(rho)], axis=1)
        step, *_ = np.linalg.lstsq(jacobian, -(rho - c[2]), rcond=None)
        c += step
        if np.abs(step).max() < 1e-4:
            break
    return Circle(*(float(v) for v in c))


@dataclass(frozen=True)
class Ellipse:
    """x(t) = centre + rotation (a cos t, b sin t), pixels; t is the eccentric anomaly.

    A circle seen at an angle (an affine view) is such an ellipse, and its t differs from
    the circle's own angle by a constant: angles along the circle are differences in t.
    """

    centre: np.ndarray  # (2,)
    a: float
    b: float
    rotation: np.ndarray  # (2, 2)

    @property
    def roundness(self) -> float:
        """Minor over major axis: the cosine of the tilt for a circle seen face-on once."""
        return min(self.a, self.b) / max(self.a, self.b)

    @property
    def mean_radius(self) -> float:
        return math.sqrt(self.a * self.b)

    def point(self, t: float) -> np.ndarray:
        return self.centre + self.rotation @ np.array([self.a * math.cos(t), self.b * math.sin(t)])

    def derivative(self, t: float) -> np.ndarray:
        return self.rotation @ np.array([-self.a * math.sin(t), self.b * math.cos(t)])

    def parameter(self, point: np.ndarray) -> float:
        """t of the ellipse point on the ray from the centre through `point`."""
        q = self.rotation.T @ (np.asarray(point, float) - self.centre)
        return math.atan2(q[1] / self.b, q[0] / self.a)


def fit_ellipse(points: np.ndarray) -> Ellipse | None:
    """OpenCV's least-squares ellipse through points (N, 2), or None when it degenerates."""
    if len(points) < 5:
        return None
    (cx, cy), (width, height), angle = cv2.fitEllipse(points.astype(np.float32))
    if not (width > 0 and height > 0 and np.isfinite([cx, cy, width, height]).all()):
        return None
    theta = math.radians(angle)
    rotation = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    return Ellipse(np.array([cx, cy]), 0.5 * width, 0.5 * height, rotation)
