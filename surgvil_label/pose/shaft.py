"""The shaft's axis in 3D from one tool mask, in closed form.

The shaft is a cylinder of known radius. Each of its two silhouette lines back-projects to
a plane through the camera centre tangent to the cylinder, so the axis runs along the
planes' intersection direction at distance r from both: depth included. Where the mask
narrows from the shaft's width to the clevis's marks the end of the shaft tube, which
fixes the position along the axis. Only roll and the wrist joints are left to search.
Where another instrument hides the tube's end, the narrowing seen is only where the tube
disappears: the axis then says so (`end_seen`), and the position along it is a bound.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

SHAFT_RADIUS = 0.00415  # metres (8.3 mm shaft)
TUBE_END = -0.0065  # z_S of the shaft tube's distal end, metres (the MJCF `shaft_tube`)
# The tube's end face is a disc seen obliquely: its ellipse keeps the mask at full width a
# little past the end, and the narrowing must last a few pixels to count. Measured on
# synthetic episodes (ground-truth masks): ~1.5 mm (median) further distal.
NARROWING_PAST_END = 0.0015
MIN_SHAFT_PIXELS = 200
PERSISTENCE = 5  # steps (pixels) a narrowing must last to end the tube


@dataclass(frozen=True)
class ShaftAxis:
    """The shaft axis in the camera frame, metres: origin estimate and unit direction (distal)."""

    origin: np.ndarray  # (3,) the shaft frame origin (pitch axis), z_S = 0
    direction: np.ndarray  # (3,) z_S
    edge_residual_px: float  # RMS distance of the edge points to their fitted lines
    # False where the tube disappears behind another instrument: its end lies at or beyond
    # the one seen, so `origin` is the nearest the shaft origin can be.
    end_seen: bool = True

    def tilted(self, angle: float) -> ShaftAxis:
        """This axis turned by `angle` (radians) about its origin, within the plane through it and the camera centre.

        The axis still projects onto the same image line: only the tilt towards or away
        from the camera changes, the one direction the silhouette lines hardly fix. It comes
        from how the two lines converge, which a segmenter's edge a pixel off can turn by
        tens of degrees along a short stretch of tube.
        """
        normal = self._line_plane_normal()
        direction = np.cos(angle) * self.direction + np.sin(angle) * np.cross(normal, self.direction)
        return replace(self, direction=direction)

    def with_tilt_of(self, direction: np.ndarray) -> ShaftAxis:
        """This axis with the tilt of `direction` (3,): that direction turned into the plane through
        the axis and the camera centre, so it projects onto the axis's image line."""
        normal = self._line_plane_normal()
        inside = direction - (direction @ normal) * normal
        return replace(self, direction=inside / np.linalg.norm(inside))

    def _line_plane_normal(self) -> np.ndarray:
        normal = np.cross(self.origin, self.direction)
        return normal / np.linalg.norm(normal)


def shaft_axis_from_mask(tool: np.ndarray, K: np.ndarray, radius: float = SHAFT_RADIUS,
                         hidden: np.ndarray | None = None, edge_px: float = 0.0) -> ShaftAxis | None:
    """Fits the shaft axis to a boolean tool mask (H, W) seen through intrinsics K (3, 3).

    `hidden` (H, W) bool: pixels of other instruments, which may cover the tool. The tool's
    outline next to them is not its silhouette.
    `edge_px`: how far the mask's edges sit outside the tool's (`FitConfig.mask_edge_px`).

    Returns None when no elongated shaft can be found (tool absent or mostly hidden).
    """
    near_hidden = None
    if hidden is not None and hidden.any():
        near_hidden = cv2.dilate(hidden.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    ridge = _ridge(tool)
    if ridge is None:
        return None
    centre, along, half_width = ridge
    distal = _distal_direction(tool, centre, along, half_width)
    tube_end_px = _tube_end(tool, centre, distal, half_width)
    # A shaft width short of the tube's end keeps the clevis out of the edge lines; a shaft
    # seen steeply, cut short by the border, may show too little tube for that margin.
    edges = next((e for margin in (2.0, 1.0)
                  if (e := _edge_lines(tool, centre, along, half_width, distal, tube_end_px, margin, near_hidden,
                                       edge_px))),
                 None)
    if edges is None:
        return None
    (line_a, line_b), residual = edges
    axis = _axis_from_tangent_planes(line_a, line_b, K, centre, radius)
    if axis is None:
        return None
    point, direction = axis
    # z_S points distally: from where the shaft enters the image towards the wrist.
    if np.dot(_project(point + 0.001 * direction, K) - _project(point, K), distal) < 0:
        direction = -direction
    tube_end = _closest_point_on_axis(tube_end_px, K, point, direction)
    end_seen = near_hidden is None or not _hidden_ahead(near_hidden, tube_end_px, distal, half_width)
    return ShaftAxis(tube_end - (TUBE_END + NARROWING_PAST_END) * direction, direction, residual, end_seen)


def _hidden_ahead(near_hidden, end_px, distal, half_width) -> bool:
    """Whether another instrument's pixels lie on the cross-sections at and just past the tube's end."""
    points = end_px + np.arange(PERSISTENCE + 3)[:, None] * distal
    return bool(_sections(near_hidden, points, distal, half_width)[1].any())


def _ridge(tool: np.ndarray):
    """Centre (2,), unit direction (2,) and half width (px) of the widest elongated part."""
    if tool.sum() < MIN_SHAFT_PIXELS:
        return None
    dist = cv2.distanceTransform(np.pad(tool.astype(np.uint8), 1, constant_values=0), cv2.DIST_L2, 5)[1:-1, 1:-1]
    # The image border cuts the shaft: measure thickness only away from it.
    dist_inner = cv2.distanceTransform(tool.astype(np.uint8), cv2.DIST_L2, 5)
    peak = float(dist.max())
    ys, xs = np.nonzero((dist > 0.75 * peak) & (dist_inner > 0.75 * peak) | (dist > 0.85 * peak))
    if len(xs) < 10 or peak < 2.0:
        return None
    points = np.stack([xs, ys], axis=1).astype(float)
    centre = points.mean(axis=0)
    _, values, axes = np.linalg.svd(points - centre, full_matrices=False)
    if values[0] < 3 * max(values[1], 1e-6):
        return None
    return centre, axes[0], peak


def _edge_lines(tool, centre, along, half_width, distal, end, margin: float = 2.0, near_hidden=None, edge_px=0.0):
    """Two image lines (a, b, c) with a x + b y + c = 0 along the shaft's silhouette.

    Only contour points of the shaft tube count: between where it enters and `margin` half
    widths short of its distal end (pixel `end`), away from the image border and from other instruments.
    """
    contours, _ = cv2.findContours(tool.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    points = np.concatenate([c[:, 0, :] for c in contours]).astype(float)
    # Silhouette lines run along the shaft; an occluder's or the image's edge does not.
    tangents = np.concatenate([np.roll(c[:, 0, :], -3, axis=0) - np.roll(c[:, 0, :], 3, axis=0) for c in contours])
    tangents = tangents / np.maximum(np.linalg.norm(tangents, axis=1, keepdims=True), 1e-9)
    parallel = np.abs(tangents @ along) > 0.97
    h, w = tool.shape
    inside = (points[:, 0] > 1) & (points[:, 0] < w - 2) & (points[:, 1] > 1) & (points[:, 1] < h - 2)
    if near_hidden is not None:
        pixels = points.astype(int)
        inside &= ~near_hidden[pixels[:, 1], pixels[:, 0]]
    before_end = (points - end) @ distal < -margin * half_width
    points = points[inside & before_end & parallel]
    normal = np.array([-along[1], along[0]])
    offset = (points - centre) @ normal
    near_edge = np.abs(np.abs(offset) - half_width) < 0.3 * half_width + 2.0
    lines, residuals = [], []
    for side in (1, -1):
        side_points = points[near_edge & (np.sign(offset) == side)]
        if len(side_points) < 20:
            return None
        # Contour pixels are the outermost inside pixels: the mask's edge is half a pixel out.
        line, residual = _fit_line(side_points + (0.5 - edge_px) * side * normal)
        lines.append(line)
        residuals.append(residual)
    return tuple(lines), float(np.sqrt(np.mean(np.square(residuals))))


def _fit_line(points: np.ndarray, rounds: int = 3):
    """Total least squares with trimming of the points furthest from the line."""
    keep = np.ones(len(points), bool)
    for _ in range(rounds):
        centre = points[keep].mean(axis=0)
        _, _, axes = np.linalg.svd(points[keep] - centre, full_matrices=False)
        normal = axes[1]
        distance = np.abs((points - centre) @ normal)
        keep = distance <= max(np.percentile(distance[keep], 90), 0.75)
    residual = float(np.sqrt(np.mean(distance[keep] ** 2)))
    return np.array([normal[0], normal[1], -normal @ centre]), residual


def _axis_from_tangent_planes(line_a, line_b, K, centre_px, radius):
    """The axis point nearest the camera and its unit direction, camera frame."""
    normals = []
    inside_ray = np.linalg.solve(K, [centre_px[0], centre_px[1], 1.0])
    for line in (line_a, line_b):
        n = K.T @ line  # the plane through the camera centre and the image line
        n /= np.linalg.norm(n)
        normals.append(n if n @ inside_ray > 0 else -n)  # the shaft lies on the positive side
    n1, n2 = normals
    direction = np.cross(n1, n2)
    if np.linalg.norm(direction) < 1e-6:
        return None
    direction /= np.linalg.norm(direction)
    gram = np.array([[n1 @ n1, n1 @ n2], [n2 @ n1, n2 @ n2]])
    alpha, beta = np.linalg.solve(gram, [radius, radius])
    point = alpha * n1 + beta * n2
    if point[2] <= 0:
        return None
    return point, direction


def _distal_direction(tool, centre, along, half_width) -> np.ndarray:
    """+-along, whichever leads from the shaft to the wrist.

    Past the end of the wide shaft, the wrist side goes on as the narrower clevis and
    jaws; the other end stops at the image border or at whatever hides the shaft there.
    """
    beyond = {}
    for sign in (1.0, -1.0):
        end = _tube_end(tool, centre, sign * along, half_width)
        past = end + sign * 0.5 * half_width * along
        cut = _cut_by_border(tool, end, along, half_width)
        beyond[sign] = -1 if cut else _width(tool, past, along, half_width)  # -1: where it enters
    return along if beyond[1.0] >= beyond[-1.0] else -along


def _cross_section(points, along, half_width) -> np.ndarray:
    """Integer pixel (column, row) across the shaft through points (..., 2), 1.6 half widths each way:
    (..., A, 2)."""
    normal = np.array([-along[1], along[0]])
    across = np.arange(-1.6 * half_width, 1.6 * half_width + 1)
    return np.round(np.asarray(points)[..., None, :] + across[:, None] * normal).astype(int)


def _cut_by_border(tool, point, along, half_width) -> bool:
    """Whether the tool's cross-section through `point` runs into the image border."""
    return bool(_sections(tool, point[None], along, half_width)[0][0])


def _width(tool, point, along, half_width) -> int:
    """Tool pixels on the cross-section through `point`, perpendicular to `along`."""
    return int(_sections(tool, point[None], along, half_width)[1][0])


def _sections(tool, points, along, half_width) -> tuple[np.ndarray, np.ndarray]:
    """For cross-sections through points (N, 2): whether the image border cuts each, and its tool pixels."""
    h, w = tool.shape
    u, v = np.moveaxis(_cross_section(points, along, half_width), -1, 0)  # (N, A) each
    outside = (u < 1) | (u >= w - 1) | (v < 1) | (v >= h - 1)
    valid = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    on_tool = valid & tool[v.clip(0, h - 1), u.clip(0, w - 1)]
    inside_tool = ~outside & on_tool
    # Tool pixels right next to a stretch outside the image: the border cuts the section.
    touches = (inside_tool[:, :-1] & outside[:, 1:]) | (outside[:, :-1] & inside_tool[:, 1:])
    in_image = (points[:, 0] >= 0) & (points[:, 0] < w) & (points[:, 1] >= 0) & (points[:, 1] < h)
    cut = ~in_image | (outside.any(1) & touches.any(1))
    return cut, on_tool.sum(1)


def _tube_end(tool, centre, distal, half_width) -> np.ndarray:
    """The point on the centre line, walking along `distal`, where the mask narrows below the tube."""
    h, w = tool.shape
    steps = np.arange(2 * max(h, w))
    points = centre + steps[:, None] * distal
    in_image = (points[:, 0] >= 0) & (points[:, 0] < w) & (points[:, 1] >= 0) & (points[:, 1] < h)
    last = len(steps) if in_image.all() else int(np.argmin(in_image)) + 1  # the walk stops at the border
    cut, widths = _sections(tool, points[:last], distal, half_width)
    # The reference is the median width just behind, not the widest: a segmenter's bump on
    # the edge then neither hides the end nor, once passed, fakes a narrowing. The
    # narrowing must hold for a few steps, so a notch does not end the tube either.
    behind = max(int(half_width / 2), 4)
    reference = np.array([np.median(widths[max(step - behind, 0) : step]) if step else widths[0]
                          for step in range(min(behind, last))])
    if last > behind:
        reference = np.concatenate([reference, np.median(sliding_window_view(widths[:-1], behind), axis=1)])
    padded = np.concatenate([widths, np.full(PERSISTENCE - 1, widths[-1])])
    ahead = sliding_window_view(padded, PERSISTENCE).max(axis=1)  # the widest of the next few steps
    narrowed = (widths < 0.95 * 2 * half_width) & (ahead < 0.92 * reference)
    stops = np.flatnonzero(cut | narrowed)
    return points[stops[0]] if len(stops) else points[last - 1]


def _closest_point_on_axis(pixel, K, point, direction) -> np.ndarray:
    """The point on the 3D axis closest to the ray through `pixel`."""
    ray = np.linalg.solve(K, [pixel[0], pixel[1], 1.0])
    ray /= np.linalg.norm(ray)
    # Minimise |t ray - (point + s direction)| over s and t.
    A = np.array([[1.0, -ray @ direction], [ray @ direction, -1.0]])
    rhs = np.array([ray @ point, direction @ point])
    t, s = np.linalg.solve(A, rhs)
    return point + s * direction


def _project(p, K) -> np.ndarray:
    q = K @ p
    return q[:2] / q[2]
