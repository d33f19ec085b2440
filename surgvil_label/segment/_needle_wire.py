"""The needle's wire in a mask that holds the needle and its thread together.

The wire is thicker than the thread: a circle fitted to the mask's deepest pixels finds
it, slices across that circle tell wire from thread by their width, and the wire is then
followed past where a tilted needle (an ellipse in the image) leaves the circle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from surgvil_label.segment._arc_fit import Circle, fit_circle_ransac

MIN_CORE_PIXELS = 12
# A wire narrower than this (half width, px) cannot be told from the thread by width.
MIN_HALF_WIDTH = 1.5
MIN_THREAD_PIXELS = 10
TAIL = 6  # centreline points that set the direction in which the wire is followed


@dataclass(frozen=True)
class Wire:
    """The needle's wire: its circle, centreline and pixels, all x/y pixels.

    `line` (M, 2) holds one centreline point per ~1 px of arc, in order of `angles` (M,)
    about the circle's centre; gaps are where the wire is hidden. `body` (N, 2) is every
    wire pixel; `half_width` the distance transform's ridge height on the wire.
    """

    circle: Circle
    line: np.ndarray
    angles: np.ndarray
    body: np.ndarray
    half_width: float


def find_wire(needle: np.ndarray) -> Wire | str:
    """The needle's wire in a needle-and-thread mask (H, W) bool, or why there is none.

    Pixels deeper than midway between the thread's and the wire's half widths seed a
    circle fit; `_trace` follows the wire along that circle, and `_extend` follows it on
    past where a tilted needle (an ellipse) leaves the circle.
    """
    distance = cv2.distanceTransform(needle.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    half_width = float(np.percentile(distance[needle], 99.5))
    thread = _thread_half_width(distance, needle, half_width)
    if half_width < MIN_HALF_WIDTH or half_width < thread + 0.5:
        return "no needle wire: nothing in the needle mask is wider than the thread (needle hidden, or under ~3 px wide)"
    seeds = np.argwhere(distance >= 0.5 * (thread + half_width))[:, ::-1].astype(float)
    fitted = fit_circle_ransac(seeds, tol=1.0 + 0.5 * half_width, min_inliers=MIN_CORE_PIXELS)
    if fitted is None:
        return "needle region too small"
    circle, on_arc = fitted
    # Midway between the wire's width, 2 * half_width - 1 (a line w px wide has a ridge
    # (w + 1) / 2 deep), and the thread's, taken a little wider, as slices across it run oblique.
    slice_width = 0.5 * (2.0 * half_width - 1.0 + 2.0 * thread - 0.5)
    traced = _trace(needle, seeds[on_arc], circle, half_width, slice_width)
    if traced is None:
        return "needle region too small"
    line, body = traced
    before, body_before = _extend(line[::-1], needle, half_width, slice_width)
    after, body_after = _extend(line, needle, half_width, slice_width)
    line = np.concatenate([before[::-1], line, after])
    body = np.concatenate([body, body_before, body_after])
    angles = np.unwrap(circle.angle(line))
    if angles[-1] < angles[0]:  # order by increasing angle, as the circle's tangent runs
        line, angles = line[::-1], angles[::-1]
    return Wire(circle, line, angles, body, half_width)


def _thread_half_width(distance: np.ndarray, needle: np.ndarray, half_width: float) -> float:
    """The thread's ridge height: the mean of the distance transform's ridge away from the wire.

    Measured rather than assumed, since a segmenter may draw the thread wider than it is.
    The mean, not the median: on a 2 px line the ridge takes 1 or 1.41 by the line's
    slope, and the median would jump between them. Without thread in view it is taken
    as 1 (a line 1-2 px wide).
    """
    ridge = needle & (distance >= cv2.dilate(distance, np.ones((3, 3), np.uint8)))
    wire = (distance >= half_width - 0.5).astype(np.uint8)
    reach = math.ceil(half_width) + 3
    near_wire = cv2.dilate(wire, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1)))
    values = distance[ridge & (near_wire == 0)]
    return float(np.mean(values)) if len(values) >= MIN_THREAD_PIXELS else 1.0


def _trace(needle: np.ndarray, seeds: np.ndarray, circle: Circle, half_width: float, slice_width: float):
    """Centreline (M, 2) and pixels (N, 2) of the wire along `circle`, or None.

    The mask's width in each 1 px slice across the circle tells wire from thread: the
    wire is the span of wide slices that hold seeds. Slices rather than the seeds
    themselves, since on a wire 3-4 px wide the distance transform's ridge dips under
    the seed depth in places.
    """
    pixels = np.argwhere(needle)[:, ::-1].astype(float)
    ring = pixels[circle.distance(pixels) <= half_width + 2.0]
    reference = _mean_direction(circle.angle(seeds))
    slices = np.floor(_unwrap(circle.angle(ring), reference) * circle.r).astype(int)
    seed_slices = np.floor(_unwrap(circle.angle(seeds), reference) * circle.r).astype(int)
    first = slices.min()
    counts = np.bincount(slices - first)
    wide = np.convolve(counts, np.ones(3) / 3, mode="same") >= slice_width
    span = _seeded_span(wide, seed_slices - first)
    if span is None:
        return None
    keep = wide[slices - first] & (slices - first >= span[0]) & (slices - first <= span[1])
    body, kept = ring[keep], slices[keep] - first
    n = np.bincount(kept)
    used = np.flatnonzero(n)
    line = np.stack([np.bincount(kept, body[:, 0])[used], np.bincount(kept, body[:, 1])[used]], axis=1) / n[used, None]
    return line, body


def _extend(line: np.ndarray, needle: np.ndarray, half_width: float, slice_width: float, max_steps: int = 200):
    """Centreline points (K, 2) and pixels past the last point of `line` while the wire stays wide.

    Steps 1 px at a time along the direction of the last few points; a step is taken
    while the next two slices across that direction hold a wire's width on average.
    """
    points, pixels = list(line[-TAIL:]), []
    for _ in range(max_steps):
        tail = np.array(points[-TAIL:])
        if len(tail) < 3:
            break
        u = tail[-1] - tail[0]
        u /= np.linalg.norm(u)
        ahead = [_slice(needle, tail[-1], u, k, half_width) for k in (1, 2)]
        if 0.5 * (len(ahead[0]) + len(ahead[1])) < slice_width or not len(ahead[0]):
            break
        points.append(ahead[0].mean(axis=0))
        pixels.append(ahead[0])
    added = np.array(points[min(len(line), TAIL):]).reshape(-1, 2)
    return added, (np.concatenate(pixels) if pixels else np.empty((0, 2)))


def _slice(needle: np.ndarray, origin: np.ndarray, u: np.ndarray, k: int, half_width: float) -> np.ndarray:
    """Mask pixels (N, 2) between k - 1/2 and k + 1/2 px ahead of `origin` along `u`, within the wire's reach across it."""
    reach = half_width + 2.0
    centre = origin + k * u
    h, w = needle.shape
    x0, x1 = max(int(centre[0] - reach - 1), 0), min(int(centre[0] + reach + 2), w)
    y0, y1 = max(int(centre[1] - reach - 1), 0), min(int(centre[1] + reach + 2), h)
    ys, xs = np.nonzero(needle[y0:y1, x0:x1])
    p = np.stack([xs + x0, ys + y0], axis=1).astype(float)
    d = p - origin
    along, across = d @ u, d @ np.array([-u[1], u[0]])
    return p[(np.abs(along - k) <= 0.5) & (np.abs(across) <= reach)]


def _seeded_span(wide: np.ndarray, seeded: np.ndarray, max_gap: int = 2) -> tuple[int, int] | None:
    """First and last slice of the runs of wide slices (gaps up to `max_gap`) that hold a seed."""
    idx = np.flatnonzero(wide)
    if not len(idx):
        return None
    breaks = np.flatnonzero(np.diff(idx) > max_gap + 1)
    starts, stops = idx[np.r_[0, breaks + 1]], idx[np.r_[breaks, len(idx) - 1]]
    runs = [(a, b) for a, b in zip(starts, stops) if np.any((seeded >= a) & (seeded <= b))]
    return (int(runs[0][0]), int(runs[-1][1])) if runs else None


def _mean_direction(angles: np.ndarray) -> float:
    return math.atan2(np.sin(angles).mean(), np.cos(angles).mean())


def _unwrap(angles: np.ndarray, reference: float) -> np.ndarray:
    """Angles moved into (reference - pi, reference + pi], so an arc never straddles the cut."""
    return np.angle(np.exp(1j * (angles - reference))) + reference
