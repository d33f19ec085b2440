"""The needle's first-frame centre and tangent from its mask (the paper's `_PO` input).

Label 2 of a mask holds the curved needle and its suture thread together. The needle's
wire is thicker than the thread, and curved: `_needle_wire` finds it by width along a
robust circle fit and follows it to its two ends. An end is the swaged end when thread
runs on from it, hidden when the tool or the image border touches it, and the free tip
otherwise.

The centre is the midpoint of the needle's arc and the tangent the arc's direction
there, pointing from the tip towards the swaged end: the convention of the synthetic
ground truth (`synth.needle`). With both ends seen, the midpoint is the arc point whose
tangent is parallel to the chord between the ends, which the tilt of the tissue does
not move (an affine view of a circular arc keeps that property). With one end hidden
it lies half the needle's arc angle (`arc_deg`, 135 for a 3/8 circle) from the end seen,
measured along an ellipse fitted to the centreline, or along the circle where too
little arc is seen for the ellipse to hold. When neither end is seen the midpoint
cannot be told, and the needle is reported as not seen.

Pixel coordinates: x right, y down, the top-left pixel's centre at (0, 0), as
`Camera.project` gives them.

`needle.json`, one document for both outcomes::

    {"frame": 0,
     "needle": {"center_px": [x, y],        # the arc's midpoint
                "tangent_px": [tx, ty],     # unit vector, towards the swaged end
                "tangent_oriented": true,   # false: no end could be told as swaged; the sign is arbitrary
                "radius_px": r,             # of the circle fitted to the wire
                "visible_arc_deg": a,       # that circle's angle between the wire's two ends in view
                "ends_seen": 2},            # 2: chord midpoint; 1: half the arc angle from the one end seen
     "reason": null}

or, when no needle is seen, `{"frame": 0, "needle": null, "reason": "..."}` with reasons
such as "no needle pixels in the first frame", "needle hidden by the tool: neither end
is seen", "needle region too small", "no needle wire: ...". The keys inside `needle`
are those of `gt.json`'s `needle`, so the two compare directly (`needle_errors`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.files import write_json
from surgvil_label.labels import OTHER_INSTRUMENT
from surgvil_label.segment._arc_fit import fit_ellipse
from surgvil_label.segment._needle_wire import Wire, find_wire

NEEDLE, TOOL_LABELS = 2, (1, 255)
ARC_DEG = 135.0  # a 3/8-circle needle, the commonest suture needle
MIN_ARC_PX = 10.0  # arc length below which the needle's shape cannot be told
# With one end hidden: below the first, a stub of wire fixes no circle worth following
# half the needle's arc; below the second, an ellipse fit strays further than the circle.
ONE_END_MIN_ARC = math.radians(40.0)
ELLIPSE_MIN_ARC = math.radians(100.0)
MIN_ROUNDNESS = 0.7  # a needle on tissue tilted up to ~45 degrees from the view


@dataclass(frozen=True)
class NeedlePose:
    """The needle in the first frame; `reason` says why not when it is not seen.

    `centre` in pixels, `tangent` a unit vector in the image, towards the swaged end when
    `oriented`; `ends_seen` 2 or 1 tells how the midpoint was placed (module docstring).
    """

    centre: tuple[float, float] | None = None
    tangent: tuple[float, float] | None = None
    reason: str | None = None
    oriented: bool = False
    radius_px: float | None = None
    visible_arc_deg: float | None = None
    ends_seen: int = 0

    def to_json(self) -> dict:
        """The `needle.json` document (schema in the module docstring)."""
        if self.centre is None:
            return {"frame": 0, "needle": None, "reason": self.reason}
        needle = {
            "center_px": [round(v, 3) for v in self.centre],
            "tangent_px": [round(v, 6) for v in self.tangent],
            "tangent_oriented": self.oriented,
            "radius_px": round(self.radius_px, 3),
            "visible_arc_deg": round(self.visible_arc_deg, 2),
            "ends_seen": self.ends_seen,
        }
        return {"frame": 0, "needle": needle, "reason": None}


def needle_pose(mask: np.ndarray, *, arc_deg: float = ARC_DEG) -> NeedlePose:
    """The needle's centre and unit tangent from a label mask (H, W) uint8 of the first frame.

    Labels: 0 background, 1 (or 255) tool, 2 needle and thread. `arc_deg` is the needle's
    arc angle, used only when one of its ends is hidden.
    """
    if not 0.0 < arc_deg < 360.0:
        raise ValueError(f"arc_deg must be in (0, 360), got {arc_deg}; a 3/8-circle needle is 135")
    mask = _check_mask(mask)
    needle = mask == NEEDLE
    if not needle.any():
        return NeedlePose(reason="no needle pixels in the first frame")
    hidden = np.isin(mask, (*TOOL_LABELS, OTHER_INSTRUMENT))
    wire = find_wire(needle)
    if isinstance(wire, str):
        return NeedlePose(reason=wire)
    if (wire.angles[-1] - wire.angles[0]) * wire.circle.r < MIN_ARC_PX:
        return NeedlePose(reason="needle region too small")
    thread = needle & ~_dilate(_raster(wire.body, mask.shape), 1)
    ends = [_end(wire, side, thread, hidden) for side in (0, -1)]
    return _pose(wire, ends, math.radians(arc_deg))


def write_needle_json(mask: str | Path | np.ndarray, out_path: str | Path, *, arc_deg: float = ARC_DEG) -> NeedlePose:
    """Writes `needle.json` for a first-frame mask (a PNG path or an (H, W) array), atomically."""
    if not isinstance(mask, np.ndarray):
        path = Path(mask)
        mask = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise ValueError(f"{path}: not a readable image; pass the episode's masks/000000.png")
    pose = needle_pose(mask, arc_deg=arc_deg)
    write_json(out_path, pose.to_json())
    return pose


def needle_errors(pose: NeedlePose, gt_needle: dict) -> tuple[float, float]:
    """Centre error (px) and tangent error (degrees) against `gt.json`'s `needle`.

    An unoriented tangent is compared modulo sign. A pose without a needle scores
    (inf, inf), so a miss counts against the benchmark's statistics rather than out of them.
    """
    if gt_needle is None:
        raise ValueError("the ground truth has no needle; score only episodes that have one")
    if pose.centre is None:
        return math.inf, math.inf
    centre_error = math.dist(pose.centre, gt_needle["center_px"])
    cos = float(np.clip(np.dot(pose.tangent, gt_needle["tangent_px"]), -1.0, 1.0))
    if not pose.oriented:
        cos = abs(cos)
    return centre_error, math.degrees(math.acos(cos))


def _check_mask(mask) -> np.ndarray:
    """The (H, W) uint8 labels, refusing anything else rather than guessing what it holds."""
    mask = np.asarray(mask)
    if mask.ndim == 3 and mask.shape[2] in (1, 3, 4):
        mask = mask[:, :, 0]  # a label PNG saved with colour channels
    if mask.ndim != 2:
        raise ValueError(f"mask must be (H, W) labels, got shape {mask.shape}")
    if mask.dtype != np.uint8:
        raise ValueError(f"mask must be uint8 labels (0 background, 1 tool, 2 needle), got {mask.dtype}; "
                         "convert with mask.astype(np.uint8)")
    return mask


@dataclass(frozen=True)
class _End:
    point: np.ndarray  # (2,) the centreline's end
    angle: float  # about the circle's centre
    threaded: bool  # the thread leaves here: the swaged end
    cover: str | None  # "tool" or "image border" where that, not the needle, ends the wire

    @property
    def seen(self) -> bool:
        return self.threaded or self.cover is None


def _end(wire: Wire, side: int, thread: np.ndarray, hidden: np.ndarray) -> _End:
    """What lies just past one end of the wire: thread (swaged end), tool or border (hidden), or nothing (tip)."""
    half_width, point = wire.half_width, wire.line[side]
    reach = 2.0 * half_width + 3.0
    window = _disk_window(point, reach, thread.shape)
    threaded = bool(window is not None and thread[window].any() and
                    _thread_run(thread, window, point) >= reach + half_width)
    # The tool hides the end only if it touches the wire's rounded end, not merely passes near.
    touch = half_width + 3.0
    h, w = thread.shape
    cap = _disk_window(point, touch, hidden.shape)
    cover = None
    if not (touch <= point[0] < w - touch and touch <= point[1] < h - touch):
        cover = "image border"
    elif cap is not None and hidden[cap].any():
        cover = "tool"
    return _End(point, float(wire.angles[side]), threaded, cover)


def _thread_run(thread: np.ndarray, window, point: np.ndarray) -> float:
    """How far (px) from `point` the thread pieces reaching into `window` run.

    A real thread runs on out of the end's neighbourhood, if only to go under the tool; a
    sliver of wire trimmed by the tool's edge stays inside it.
    """
    _, labels = cv2.connectedComponents(thread.astype(np.uint8), connectivity=8)
    touching = np.unique(labels[window])
    ys, xs = np.nonzero(np.isin(labels, touching[touching > 0]))
    return float(np.hypot(xs - point[0], ys - point[1]).max()) if len(xs) else 0.0


def _disk_window(point: np.ndarray, radius: float, shape) -> tuple[np.ndarray, np.ndarray] | None:
    """Index arrays of the pixels within `radius` of `point` (clipped to the image)."""
    h, w = shape
    x0, x1 = max(int(point[0] - radius), 0), min(int(point[0] + radius) + 1, w)
    y0, y1 = max(int(point[1] - radius), 0), min(int(point[1] + radius) + 1, h)
    if x0 >= x1 or y0 >= y1:
        return None
    ys, xs = np.mgrid[y0:y1, x0:x1]
    inside = np.hypot(xs - point[0], ys - point[1]) <= radius
    return ys[inside], xs[inside]


def _pose(wire: Wire, ends: list[_End], arc: float) -> NeedlePose:
    """The midpoint and tangent from whichever ends are seen; a pose with a reason when neither is."""
    seen = [e for e in ends if e.seen]
    if len(seen) == 2:
        along = ends[1].point - ends[0].point
        if np.linalg.norm(along) < MIN_ARC_PX:
            return NeedlePose(reason="needle shape not recognised: its two ends meet")
        centre = _chord_midpoint(wire, ends)
    elif len(seen) == 1:
        if wire.angles[-1] - wire.angles[0] < ONE_END_MIN_ARC:
            cover = next(e.cover for e in ends if not e.seen)
            return NeedlePose(reason=f"needle hidden by the {cover}: too little of its arc in view to place the midpoint")
        centre, along = _midpoint_from_end(wire, seen[0], ends, arc)
    else:
        covers = sorted({e.cover for e in ends})
        return NeedlePose(reason=f"needle hidden by the {' and the '.join(covers)}: neither end is seen")
    along, oriented = _orient(along / np.linalg.norm(along), ends)
    return NeedlePose((float(centre[0]), float(centre[1])), (float(along[0]), float(along[1])), None, oriented,
                      wire.circle.r, math.degrees(wire.angles[-1] - wire.angles[0]), len(seen))


def _chord_midpoint(wire: Wire, ends: list[_End]) -> np.ndarray:
    """The centreline point farthest from the chord between the ends (tangent parallel to it).

    A parabola through the centreline around that point locates it to a fraction of a
    pixel; where the middle is hidden, the circle's midpoint stands in.
    """
    origin, chord = ends[0].point, ends[1].point - ends[0].point
    length = float(np.linalg.norm(chord))
    u = chord / length
    n = np.array([-u[1], u[0]])
    s, d = (wire.line - origin) @ u, (wire.line - origin) @ n
    if np.median(d) < 0:
        d, n = -d, -n
    peak = s[np.argmax(d)]
    near = np.abs(s - peak) <= 0.25 * length
    fallback = wire.circle.point(0.5 * (ends[0].angle + ends[1].angle))
    if near.sum() < 5 or np.ptp(s[near]) < 0.2 * length:
        return fallback
    a, b, c = np.polyfit(s[near], d[near], 2)
    if a >= 0:
        return fallback
    vertex = -b / (2 * a)
    return origin + vertex * u + (a * vertex * vertex + b * vertex + c) * n


def _midpoint_from_end(wire: Wire, seen: _End, ends: list[_End], arc: float) -> tuple[np.ndarray, np.ndarray]:
    """Half the needle's arc angle from the end that is seen.

    Measured along an ellipse fitted to the centreline, which follows a tilted needle,
    where enough of the arc is seen for that fit to hold (on shorter arcs it strays
    further than the circle does), else along the fitted circle. The centreline ends
    inside the wire's rounded end, past where the arc itself ends, by `_end_inset`;
    that much is taken back first.
    """
    inset = _end_inset(wire.half_width)
    ellipse = fit_ellipse(wire.line) if wire.angles[-1] - wire.angles[0] >= ELLIPSE_MIN_ARC else None
    if ellipse is not None and ellipse.roundness >= MIN_ROUNDNESS:
        other = ends[1] if seen is ends[0] else ends[0]
        t = ellipse.parameter(seen.point)
        inward = math.copysign(1.0, math.remainder(ellipse.parameter(other.point) - t, 2 * math.pi))
        mid = t + inward * (inset / ellipse.mean_radius + 0.5 * arc)
        along = ellipse.derivative(mid)
        if np.dot(along, ends[1].point - ends[0].point) < 0:  # run from ends[0] to ends[1], as the circle's does
            along = -along
        return ellipse.point(mid), along
    circle = wire.circle
    inward = 1.0 if seen is ends[0] else -1.0  # ends[0] is at the smaller angle
    mid = seen.angle + inward * (inset / circle.r + 0.5 * arc)
    return circle.point(mid), circle.tangent(mid)


def _end_inset(half_width: float) -> float:
    """How far past the arc's end (px) the centreline runs into the wire's rounded end.

    About half the wire's true half width (the ridge height less half a pixel): measured
    on synthetic needles at 640x360 and 960x540, tips and swaged ends alike.
    """
    return 0.5 * (half_width - 0.5)


def _orient(along: np.ndarray, ends: list[_End]) -> tuple[np.ndarray, bool]:
    """Points `along` (which runs from ends[0] to ends[1]) towards the swaged end, when it is known.

    The swaged end is the one the thread leaves; failing that, a tip seen with no thread
    at it is the free tip, so the other end is swaged.
    """
    first, last = ends
    if first.threaded != last.threaded:
        return (along if last.threaded else -along), True
    if not (first.threaded or last.threaded) and first.seen != last.seen:
        return (along if first.seen else -along), True
    return along, False


def _raster(points: np.ndarray, shape) -> np.ndarray:
    image = np.zeros(shape, bool)
    xy = points.astype(int)
    image[xy[:, 1], xy[:, 0]] = True
    return image


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)
