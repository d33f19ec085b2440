"""Several instruments in view: split the tool mask into instances, track them, keep the target.

The segmenter labels every instrument "tool" (1). Here each frame's tool pixels become
instances (connected components of the slightly opened mask, specks dropped) that are
tracked through the episode by overlap with where each track was last seen, shifted by its
motion. Crossing instruments merge into one component; its pixels are split between the
tracks that overlap it: each track's shaft is measured in the frame itself, from where it
enters the view inward as long as its edges run on unbroken, and keeps those pixels; the
rest (jaws, crossings) go to the track whose predicted region and shaft axis are nearest.
Instruments already touching when first seen (no history) are told
apart by where their shafts enter the view: each stretch of the image border a component
crosses seeds one shaft. A track unseen for up to `memory_frames` frames is re-identified
when a component reappears near its predicted region.

A shot that opens with instruments already touching has no history to split them by: its
opening frames, up to the first where the instruments lie apart, are tracked again
backwards from that frame (`track_opening_backwards`), so that each split has the
history of frames already apart.

A scene cut ends every track: the next shot's instruments get new ids. The episode
folder's files are written by `instance_folder.py`.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np

from surgvil_label.segment._shaft_entries import _new_entries, _shafts

Target = tuple[int, int] | Literal["auto"]
TOO_MANY_TRACKS = ("more than 255 instrument tracks in one episode; the tool masks are too fragmented to track "
                   "(check the segmentation) or split the video into shorter episodes")
_K3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True)
class InstanceConfig:
    open_radius_px: int = 1  # opening that breaks 1-2 px bridges between touching instruments
    min_area_frac: float = 5e-4  # components smaller than this fraction of the frame are specks
    memory_frames: int = 10  # a track unseen for longer is finished
    max_extrapolate_frames: int = 5  # motion is extrapolated at most this far into a disappearance
    link_fraction: float = 0.2  # a component belongs to a track covering this much of its predicted region
    reid_frac: float = 0.15  # a lost track is re-identified within this fraction of the image diagonal
    region_weight: float = 8.0  # cost per px outside a track's predicted region, against 1 per px off its axis
    region_cap_px: float = 3.0  # ... counted up to this many px, so unseen shaft parts go by the axis
    entry_min_frac: float = 0.03  # a shaft meets the border along at least this fraction of the image's short side
    entry_inset_frac: float = 0.1  # entries are looked for this far inside the image border
    entry_depth_frac: float = 0.3  # a newly entering shaft's axis is fitted this deep into the image
    band_edge_frac: float = 0.3  # a shaft ends where an edge jumps this fraction of its half-width
    foreign_run_widths: float = 1.5  # ... or where its axis runs this many widths inside another's predicted region
    snap_px: int = 20  # a target point this close to an instrument selects it
    # Tracking runs on masks at most this wide (larger ones are shrunk, the ids scaled back up):
    # the px settings above hold at that size, and it is fast.
    work_width: int = 320

    def __post_init__(self):
        if (self.open_radius_px < 0 or not 0 <= self.min_area_frac < 1 or self.memory_frames < 0
                or not self.foreign_run_widths > 0):
            raise ValueError(f"bad instance config: {self}")


@dataclass
class _Track:
    id: int
    mask: np.ndarray  # (H, W) bool where it was last seen
    last_seen: int  # frame index
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(2))  # px/frame (x, y) of the centroid

    @property
    def centroid(self) -> np.ndarray:
        ys, xs = np.nonzero(self.mask)
        return np.array([xs.mean(), ys.mean()])


class _Tracker:
    """One frame at a time: tool mask (H, W) bool in, track ids (H, W) uint8 out."""

    def __init__(self, config: InstanceConfig):
        self.config, self.tracks, self.t, self.next_id = config, {}, 0, 1

    def step(self, tool: np.ndarray) -> np.ndarray:
        c, t = self.config, self.t
        self.tracks = {k: tr for k, tr in self.tracks.items() if t - tr.last_seen <= c.memory_frames + 1}
        preds = {k: self._predict(tr) for k, tr in self.tracks.items()}
        active = [k for k, tr in self.tracks.items() if tr.last_seen == t - 1]
        parts: dict[int, np.ndarray] = {}
        unclaimed = []
        comps = _components(tool, c)
        links = [[k for k in active if _linked(comp, preds[k], c.link_fraction)] for comp in comps]
        # A track goes on in one component only, the one holding most of it: where its last
        # part (a split gone wrong) falls apart in two, the rest is another instrument.
        for k in active:
            holders = [i for i, linked in enumerate(links) if k in linked]
            if len(holders) > 1:
                keep = max(holders, key=lambda i: np.count_nonzero(comps[i] & preds[k]))
                for i in holders:
                    if i != keep:
                        links[i].remove(k)
        for comp, linked in zip(comps, links):
            seeds = _new_entries(comp, [preds[k] for k in linked], c)
            if len(linked) + len(seeds) < 2:
                (unclaimed.append(comp) if not linked else _add(parts, linked[0], comp))
                continue
            shafts = _shafts(comp, [preds[k] for k in linked], c)
            split = _split(comp, [(preds[k], None) for k in linked] + seeds, c, shafts)
            for k, part in zip(linked, split):
                _add(parts, k, part)
            unclaimed += [part for part in split[len(linked):] if part.any()]
        for comp in sorted(unclaimed, key=lambda m: -m.sum()):
            lost = {k: preds[k] for k in self.tracks if k not in parts}
            _add(parts, _reidentify(comp, lost, c) or self._new_id(), comp)
        labels = np.zeros(tool.shape, np.uint8)
        for k in sorted(parts, key=lambda k: -parts[k].sum()):  # smaller parts stay on top
            labels[parts[k]] = k
        labels = _grow(labels, tool)
        self._update(labels)
        self.t += 1
        return labels

    def _predict(self, tr: _Track) -> np.ndarray:
        """Where a track is expected in the current frame (H, W) bool: moved on at its velocity."""
        dx, dy = tr.velocity * min(self.t - tr.last_seen, self.config.max_extrapolate_frames)
        moved = cv2.warpAffine(tr.mask.astype(np.uint8), np.float32([[1, 0, dx], [0, 1, dy]]), tr.mask.shape[::-1],
                               flags=cv2.INTER_NEAREST)
        return moved > 0

    def _new_id(self) -> int:
        if self.next_id > 255:
            raise ValueError(TOO_MANY_TRACKS)
        self.next_id += 1
        return self.next_id - 1

    def _update(self, labels: np.ndarray) -> None:
        for k in np.unique(labels[labels > 0]):
            mask = labels == k
            tr = self.tracks.get(int(k))
            if tr is None:
                self.tracks[int(k)] = _Track(int(k), mask, self.t)
                continue
            old, gap = tr.centroid, self.t - tr.last_seen
            tr.mask, tr.last_seen = mask, self.t
            # Smoothed: a partial occlusion moves the centroid without the instrument moving.
            tr.velocity = 0.5 * tr.velocity + 0.5 * (tr.centroid - old) / gap


def _add(parts: dict[int, np.ndarray], k: int, part: np.ndarray) -> None:
    parts[k] = parts[k] | part if k in parts else part


def _components(tool: np.ndarray, config: InstanceConfig) -> list[np.ndarray]:
    """Connected components (each (H, W) bool) of the opened tool mask, specks dropped."""
    mask = tool.astype(np.uint8)
    if config.open_radius_px:
        r = config.open_radius_px
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    min_area = max(1.0, config.min_area_frac * tool.size)
    return [labels == i for i in range(1, n) if stats[i, cv2.CC_STAT_AREA] >= min_area]


def _linked(comp: np.ndarray, pred: np.ndarray, fraction: float) -> bool:
    """Whether a component covers enough of a track's predicted region, or lies mostly inside it."""
    inter = np.count_nonzero(comp & pred)
    return inter > 0 and (inter >= fraction * np.count_nonzero(pred) or inter >= 0.5 * np.count_nonzero(comp))


def _split(comp: np.ndarray, regions: list[tuple], config: InstanceConfig,
           shafts: list[tuple | None] = ()) -> list[np.ndarray]:
    """A merged component's pixels (H, W) bool, each given to the region (H, W) bool of least cost.

    Cost = distance (px) to the region's shaft axis (principal axis, as far as the region
    reaches, or on past its far end for a shaft seen only where it enters at border point
    (x, y)) + `region_weight` x distance to the region (counted up to `region_cap_px`).
    The axis decides along straight shafts, also for shaft parts not seen before, so a
    crossing is not taken for two shafts bouncing off each other; the region term keeps
    an axis from claiming another instrument's pixels it passes near. Where `shafts`
    gives a track its shaft measured in this frame ((pixels (H, W) bool, border point) or
    None, per region), the axis is that shaft's, and its pixels are the track's unless
    another track's shaft holds them too.
    """
    ys, xs = np.nonzero(comp)
    points = np.stack([xs, ys], 1).astype(float)
    costs = []
    shafts = list(shafts) + [None] * (len(regions) - len(shafts))
    for (region, border_point), shaft in zip(regions, shafts):
        outside = cv2.distanceTransform((~region).astype(np.uint8), cv2.DIST_L2, 3)[ys, xs]
        axis = _axis_distance(*((region, points, border_point) if shaft is None else (shaft[0], points, shaft[1])))
        costs.append(axis + config.region_weight * np.minimum(outside, config.region_cap_px))
    best = np.argmin(np.stack(costs), axis=0)
    owners = [i for i, shaft in enumerate(shafts) if shaft is not None]
    if owners:
        inside = np.stack([shafts[i][0][ys, xs] for i in owners])
        sole = inside.sum(0) == 1
        best[sole] = np.array(owners)[np.argmax(inside[:, sole], axis=0)]
    parts = [np.zeros_like(comp) for _ in regions]
    for i, part in enumerate(parts):
        part[ys[best == i], xs[best == i]] = True
    return parts


def _axis_distance(region: np.ndarray, points: np.ndarray, border_point=None) -> np.ndarray:
    """Distance (px) of points (N, 2) x, y from the axis segment of a region (H, W) bool.

    The segment is the region's principal axis, cut where its pixels end along it, so two
    instruments meeting end to end (nearly collinear) are told apart by where each stops;
    with a `border_point` the end away from it stays open.
    """
    ys, xs = np.nonzero(region)
    if len(xs) < 2:
        return np.zeros(len(points))
    coords = np.stack([xs, ys], 1).astype(float)
    mean = coords.mean(0)
    direction = np.linalg.eigh(np.cov((coords - mean).T))[1][:, -1]
    along = (coords - mean) @ direction
    lo, hi = along.min(), along.max()
    if border_point is not None:
        inward = (np.asarray(border_point) - mean) @ direction < 0
        lo, hi = (lo, np.inf) if inward else (-np.inf, hi)
    d = points - mean
    s = d @ direction
    beyond = np.maximum(s - hi, 0) + np.maximum(lo - s, 0)
    return np.hypot(d[:, 0] * direction[1] - d[:, 1] * direction[0], beyond)


def _reidentify(comp: np.ndarray, lost: dict[int, np.ndarray], config: InstanceConfig) -> int | None:
    """The unassigned track nearest to a component (px from its predicted region), if near enough."""
    best, best_distance = None, config.reid_frac * float(np.hypot(*comp.shape))
    for k, region in lost.items():
        if not region.any():  # moved out of the image
            continue
        distance = cv2.distanceTransform((~region).astype(np.uint8), cv2.DIST_L2, 3)[comp].min()
        if distance <= best_distance:
            best, best_distance = k, distance
    return best


def _grow(labels: np.ndarray, tool: np.ndarray) -> np.ndarray:
    """Spreads ids through the tool pixels they touch, so the opening's losses (thin jaws) are
    given back to their instrument; pixels connected to no instance stay 0."""
    pending = tool & (labels == 0)
    while pending.any():
        grown = cv2.dilate(labels, _K3)
        fill = pending & (grown > 0)
        if not fill.any():
            break
        labels[fill] = grown[fill]
        pending &= ~fill
    return labels


def track_instances(tool_masks: Iterable[np.ndarray], config: InstanceConfig = InstanceConfig(),
                    cuts: Collection[int] = ()) -> Iterator[np.ndarray]:
    """Track ids (H, W) uint8 per frame for tool masks (H, W) bool, in order.

    0 is no instrument; k >= 1 is track k, the same instrument in every frame it is seen
    (through crossings and disappearances of up to `config.memory_frames` frames). Ids
    count up in order of first appearance (in one frame, larger instruments first).
    A frame in `cuts` starts a new shot: no track goes on into it.
    """
    tracker = _Tracker(config)
    for i, tool in enumerate(tool_masks):
        if i in cuts:
            tracker.tracks = {}
        tool = np.asarray(tool, dtype=bool)
        h, w = tool.shape
        if w <= config.work_width:
            yield tracker.step(tool)
            continue
        small = cv2.resize(tool.astype(np.float32), _tracking_size(tool.shape, config),
                           interpolation=cv2.INTER_AREA) >= 0.5
        ids = cv2.resize(tracker.step(small), (w, h), interpolation=cv2.INTER_NEAREST)
        yield _grow(np.where(tool, ids, 0).astype(np.uint8), tool)


def _tracking_size(shape: tuple[int, ...], config: InstanceConfig) -> tuple[int, int]:
    """(width, height) a frame of `shape` (H, W) is tracked at: `config.work_width` wide, aspect kept."""
    h, w = shape[:2]
    return config.work_width, max(1, round(h * config.work_width / w))


def instruments_apart(ids: np.ndarray, config: InstanceConfig = InstanceConfig()) -> bool:
    """Whether each component of a frame's instrument pixels (track ids (H, W)) holds one track,
    the components as the tracker sees them (`touching_tracks`)."""
    return not touching_tracks(ids, config)


def touching_tracks(ids: np.ndarray, config: InstanceConfig = InstanceConfig()) -> set[int]:
    """The tracks of a frame (track ids (H, W)) that share a component of its instrument pixels
    with another track: where they meet, their split is the tracker's guess. The components
    are as the tracker sees them: at its working size, opened, specks dropped (so a bridge of
    a pixel or two between two tracks does not count as touching)."""
    if ids.shape[1] > config.work_width:
        ids = cv2.resize(ids, _tracking_size(ids.shape, config), interpolation=cv2.INTER_NEAREST)
    touching = set()
    for part in _components(ids > 0, config):
        tracks = np.unique(ids[part])
        tracks = tracks[tracks > 0]
        if len(tracks) > 1:
            touching.update(int(k) for k in tracks)
    return touching


def track_opening_backwards(tool_at: Callable[[int], np.ndarray], ids_at: Callable[[int], np.ndarray],
                            write: Callable[[int, np.ndarray], None], start: int, end: int,
                            config: InstanceConfig = InstanceConfig(), next_id: int = 1) -> int:
    """Tracks a shot's frames [start, end) before the first whose instruments lie apart again,
    backwards from that frame, and `write`s their ids; a shot apart from its start, or never,
    is left as tracked forwards. Frames come by index: `tool_at` the tool mask (H, W) bool,
    `ids_at` the forward track ids. Backward tracks take the forward ids they overlap in that
    frame; an instrument only they show gets a new one from `next_id`. Returns the next unused id.
    """
    apart = next((i for i in range(start, end) if instruments_apart(ids_at(i), config)), start)
    if apart == start:
        return next_id
    order = range(apart, start - 1, -1)
    tracked = track_instances((tool_at(i) for i in order), config)
    mapping = backward_ids(ids_at(apart), next(tracked), next_id)  # frame `apart` keeps its forward ids
    for i, ids in zip(order[1:], tracked):
        for k in np.unique(ids[ids > 0]):  # an instrument the frames after never showed
            mapping.setdefault(int(k), max([next_id - 1, *mapping.values()]) + 1)
        if max(mapping.values(), default=0) > 255:
            raise ValueError(TOO_MANY_TRACKS)
        lookup = np.zeros(256, np.uint8)
        lookup[list(mapping)] = list(mapping.values())
        write(i, lookup[ids])
    return max([next_id - 1, *mapping.values()]) + 1


def backward_ids(forward: np.ndarray, backward: np.ndarray, next_id: int) -> dict[int, int]:
    """Backward-tracked ids -> forward ones, matched by overlap in the frame both tracks start
    from (instruments apart, so each part is one instrument); unmatched ones get new ids from `next_id`."""
    mapping = {}
    for k in (int(k) for k in np.unique(backward[backward > 0])):
        shared = forward[(backward == k) & (forward > 0)]
        if shared.size:
            mapping[k] = int(np.bincount(shared).argmax())
        else:
            mapping[k], next_id = next_id, next_id + 1
    return mapping


def parse_target(text: str) -> Target:
    """`"auto"` or `"X,Y"` (pixels of the first frame) as given on the CLI or in the upload form."""
    text = text.strip().lower()
    if text == "auto":
        return "auto"
    try:
        x, y = (int(round(float(v))) for v in text.split(","))
    except (ValueError, OverflowError):
        raise ValueError(f"target {text!r}: give 'auto' or a point X,Y in pixels of the first frame, "
                         "e.g. 410,220") from None
    return x, y


def choose_target(first: np.ndarray, frames_visible: dict[int, int], target: Target,
                  snap_px: int = InstanceConfig.snap_px) -> int:
    """The target track id.

    `first` is the first frame's ids (H, W) uint8; `frames_visible` maps each id to the
    frames it is seen in. A point (x, y) (pixels of the first frame, x right, y down)
    picks the instrument under it, or the nearest within `snap_px`. "auto" picks the
    instrument visible in the most frames (ties: the earlier id). The masks carry no
    instrument type, so "auto" cannot prefer the episode's instrument kind.
    """
    if target == "auto":
        if not frames_visible:
            raise ValueError("no instrument in any mask of the episode; check the segmentation")
        return max(sorted(frames_visible), key=lambda k: frames_visible[k])
    x, y = target
    h, w = first.shape
    if not (0 <= x < w and 0 <= y < h):
        raise ValueError(f"target ({x}, {y}) is outside the {w}x{h} first frame; give X,Y inside it or 'auto'")
    if first[y, x]:
        return int(first[y, x])
    if not first.any():
        raise ValueError(f"target ({x}, {y}): no instrument in the first frame; use 'auto' or a later episode start")
    ids = [int(k) for k in np.unique(first[first > 0])]
    distances = [cv2.distanceTransform((first != k).astype(np.uint8), cv2.DIST_L2, 5)[y, x] for k in ids]
    if min(distances) > snap_px:
        ys, xs = np.nonzero(first)
        centres = ", ".join(f"{k} at ({xs[first[ys, xs] == k].mean():.0f}, {ys[first[ys, xs] == k].mean():.0f})"
                            for k in ids)
        raise ValueError(f"target ({x}, {y}): no instrument within {snap_px} px in the first frame "
                         f"(instruments there: {centres}); click on one or use 'auto'")
    return ids[int(np.argmin(distances))]


def identity_switches(pred: Iterable[np.ndarray], gt: Iterable[np.ndarray], min_iou: float = 0.5) -> int:
    """How often a ground-truth instrument's matched predicted id changes over the episode.

    Per frame, predicted and true ids (H, W) uint8 are matched one-to-one by IoU (pairs
    under `min_iou` unmatched); a switch is a true id matched to another predicted id than
    at its previous match (frames where it is unmatched are skipped), as in CLEAR MOT.
    """
    from scipy.optimize import linear_sum_assignment

    last: dict[int, int] = {}
    switches = 0
    for p, g in zip(pred, gt, strict=True):
        p_ids, g_ids = np.unique(p[p > 0]), np.unique(g[g > 0])
        iou = np.array([[np.count_nonzero((g == a) & (p == b)) / np.count_nonzero((g == a) | (p == b))
                         for b in p_ids] for a in g_ids]).reshape(len(g_ids), len(p_ids))
        for i, j in zip(*linear_sum_assignment(-iou)):
            if iou[i, j] >= min_iou:
                a, b = int(g_ids[i]), int(p_ids[j])
                switches += a in last and last[a] != b
                last[a] = b
    return switches
