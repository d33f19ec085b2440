"""Where instrument shafts enter the view, and how far each reaches into a merged mask.

Instruments reach into an endoscope's view from outside it, so each stretch of the image
border a tool mask crosses is one shaft. Measured in the current frame, a shaft's band
(its axis and width, followed inward until the mask's edges jump at the jaws or where
another instrument joins) tells merged instruments apart without leaning on last frame's
split, which would carry any error on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from surgvil_label.segment.instances import InstanceConfig


def _border_runs(comp: np.ndarray, min_px: int, inset: int) -> list[np.ndarray]:
    """Where a component crosses a loop `inset` px inside the image border: runs of at least
    `min_px` pixels, each (N, 2) x, y, following the loop round (so a run may turn a corner).

    Inside, not on, the border: the view's edge is often dark (vignetting) or hidden by
    tissue, so a shaft from outside the view first shows a little way in.
    """
    h, w = comp.shape
    comp = comp[inset:h - inset, inset:w - inset]
    h, w = comp.shape
    xs = np.r_[np.arange(w), np.full(h - 1, w - 1), np.arange(w - 2, -1, -1), np.zeros(h - 2, int)]
    ys = np.r_[np.zeros(w, int), np.arange(1, h), np.full(w - 1, h - 1), np.arange(h - 2, 0, -1)]
    on = comp[ys, xs]
    if on.all() or not on.any():
        return [np.stack([xs, ys], 1) + inset] if on.all() else []
    start = int(np.argmin(on))  # begin off the component, so no run wraps past the end
    xs, ys, on = np.roll(xs, -start), np.roll(ys, -start), np.roll(on, -start)
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
    return [np.stack([xs[a:b], ys[a:b]], 1) + inset for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_px]


def _new_entries(comp: np.ndarray, preds: list[np.ndarray], config: InstanceConfig) -> list[tuple]:
    """Shafts entering a component at the border where no linked track enters: (region, border point) each.

    Instruments reach into an endoscope's view from outside it, so each stretch of border a
    component crosses is one shaft. The region is the component within `entry_depth_frac`
    of that stretch (nearer it than any other stretch); it seeds a shaft axis.
    """
    h, w = comp.shape
    runs = _border_runs(comp, max(3, int(config.entry_min_frac * min(h, w))), int(config.entry_inset_frac * min(h, w)))
    if len(runs) < 2 and not preds:
        return []
    distances = []
    for run in runs:
        mask = np.ones(comp.shape, np.uint8)
        mask[run[:, 1], run[:, 0]] = 0
        distances.append(cv2.distanceTransform(mask, cv2.DIST_L2, 3))
    nearest = np.argmin(distances, axis=0) if distances else None
    # A track's entry slides along the border as it moves: known within a shaft's width or so.
    tolerance = config.entry_min_frac * 2 * min(h, w)
    near = [cv2.distanceTransform((~p).astype(np.uint8), cv2.DIST_L2, 3) for p in preds]
    entries = []
    for i, run in enumerate(runs):
        if any(d[run[:, 1], run[:, 0]].min() <= tolerance for d in near):
            continue
        region = comp & (nearest == i) & (distances[i] <= config.entry_depth_frac * min(h, w))
        entries.append((region, run.mean(0)))
    return entries


def _shafts(comp: np.ndarray, preds: list[np.ndarray], config: InstanceConfig) -> list[tuple | None]:
    """Per track, its shaft as seen in this frame: (pixels (H, W) bool, border point (x, y)), or None.

    A track's shaft is measured where it enters the view, at the border run of the
    component that its predicted region covers: the component's pixels there (not
    predicted for another track) give the shaft's axis and width, and the shaft goes on
    inward along that axis while the component keeps its edges. It ends where the
    instrument narrows (the jaws) or another instrument joins it side by side, so where
    two instruments meet tip to tip each keeps its own shaft, measured afresh in each
    frame rather than carried over from the previous frame's split, whose errors would
    otherwise grow from frame to frame.
    """
    h, w = comp.shape
    short = min(h, w)
    runs = _border_runs(comp, max(3, int(config.entry_min_frac * short)), int(config.entry_inset_frac * short))
    near = [cv2.distanceTransform((~p).astype(np.uint8), cv2.DIST_L2, 3) for p in preds]
    covered = np.array([[np.mean(d[run[:, 1], run[:, 0]] <= 2) for run in runs] for d in near])
    covered = covered.reshape(len(preds), len(runs))
    # A run is a track's entry where its predicted region covers most of it, twice as much as any other's.
    runner_up = np.sort(covered, axis=0)[-2] if len(preds) > 1 else np.zeros(len(runs))
    owned = (covered >= 0.5) & (covered == covered.max(0, initial=0)) & (covered >= 2 * runner_up)
    shafts = []
    for k in range(len(preds)):
        own = np.flatnonzero(owned[k])
        band = None
        if len(own):
            run = runs[max(own, key=lambda i: len(runs[i]))]
            others = np.any([p for j, p in enumerate(preds) if j != k], axis=0)
            band = _shaft_band(comp, run, preds[k] & ~others, config, others & ~preds[k])
        shafts.append(None if band is None else (band, run.mean(0)))
    return shafts


def _entry_axis(comp: np.ndarray, run: np.ndarray, own: np.ndarray, config: InstanceConfig) -> tuple | None:
    """A shaft's axis where it enters at border run (N, 2) x, y, fitted to the pixels of `comp`
    and `own` (both (H, W) bool) near the run: (origin (x, y) on the axis level with the run,
    unit direction inward, half-width px), or None where too few pixels are seen."""
    h, w = comp.shape
    mask = np.ones(comp.shape, np.uint8)
    mask[run[:, 1], run[:, 0]] = 0
    depth = cv2.distanceTransform(mask, cv2.DIST_L2, 3)
    ys, xs = np.nonzero(comp & own & (depth <= config.entry_depth_frac * min(h, w)))
    if len(xs) < 20:
        return None
    coords = np.stack([xs, ys], 1).astype(float)
    mean = coords.mean(0)
    direction = np.linalg.eigh(np.cov((coords - mean).T))[1][:, -1]
    start = run.mean(0)
    if (mean - start) @ direction < 0:
        direction = -direction
    normal = np.array([-direction[1], direction[0]])
    half = 2 * np.mean(np.abs((coords - mean) @ normal))  # a uniform band's |offset| averages half its half-width
    return start + ((mean - start) @ normal) * normal, direction, half


def _shaft_band(comp: np.ndarray, run: np.ndarray, own: np.ndarray, config: InstanceConfig,
                foreign: np.ndarray | None = None) -> np.ndarray | None:
    """The pixels (H, W) bool of the shaft entering `comp` at border run (N, 2) x, y, or None
    where it is seen for less than its width; its axis is fitted to `comp & own` near the run.

    `foreign` (H, W) bool: where other instruments are expected. Another instrument
    crossing over the shaft covers its axis for about a width; one meeting it end to end,
    nearly in line, covers it on and on, with edges that go on as the shaft's would (held
    in line by the crossing rows, whose edges are not seen). The band ends where its axis
    has run inside `foreign` for longer than `config.foreign_run_widths` shaft widths.
    """
    axis = _entry_axis(comp, run, own, config)
    if axis is None:
        return None
    origin, direction, half = axis
    normal = np.array([-direction[1], direction[0]])
    # The component straightened along the axis: row = px along it from the border run,
    # column = px across it (the axis in the middle); 2 = outside the image.
    reach, length = int(np.ceil(3 * half)) + 1, int(np.hypot(*comp.shape))
    along, across = np.mgrid[:length, -reach:reach + 1].astype(np.float32)
    map_x = (origin[0] + along * direction[0] + across * normal[0]).astype(np.float32)
    map_y = (origin[1] + along * direction[1] + across * normal[1]).astype(np.float32)
    strip = cv2.remap(comp.astype(np.uint8), map_x, map_y, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                      borderValue=2)
    axis_foreign = np.zeros(length, bool) if foreign is None else cv2.remap(
        foreign.astype(np.uint8), map_x[:, reach:reach + 1], map_y[:, reach:reach + 1], cv2.INTER_NEAREST)[:, 0] > 0
    # Per row, the edges (first column, one past the last) of the component's run through the axis.
    off, rows = strip != 1, np.arange(length)
    lo, hi = reach - np.argmax(off[:, reach::-1], axis=1), reach + np.argmax(off[:, reach:], axis=1)
    # Rows whose run reaches the image border or fills the whole strip (another instrument
    # crossing over) do not show the shaft's edges: the shaft goes on through them unchecked.
    unknown = (strip[rows, lo - 1] == 2) | (strip[rows, np.minimum(hi, 2 * reach)] == 2) | ~off[:, 0] | ~off[:, -1]
    # Along a shaft its edges move slowly (perspective); its end, or another instrument
    # alongside, moves an edge suddenly against the rows just before.
    tolerance = max(2.0, config.band_edge_frac * half)
    edges, seen = [], []
    foreign_since = None  # (row, rows seen) where the axis entered `foreign`
    for row in range(length):
        if strip[row, reach] != 1:
            break
        if not axis_foreign[row]:
            foreign_since = None
        elif foreign_since is None:
            foreign_since = (row, len(seen))
        elif row - foreign_since[0] > 2 * half * config.foreign_run_widths:
            edges, seen = edges[: foreign_since[0]], seen[: foreign_since[1]]
            break
        if unknown[row]:
            edges.append((lo[row], hi[row]))
            continue
        if len(seen) >= 3:
            ref_lo, ref_hi = np.median(seen[-8:], axis=0)
            if max(abs(lo[row] - ref_lo), abs(hi[row] - ref_hi)) > tolerance:
                break
        seen.append((lo[row], hi[row]))
        edges.append(seen[-1])
    if len(seen) < 2 * half:  # too short to tell a shaft from the jaws
        return None
    edges = np.array(edges)
    ys, xs = np.nonzero(comp)
    d = np.stack([xs, ys], 1) - origin
    row, col = np.rint(d @ direction).astype(int), np.rint(d @ normal).astype(int) + reach
    r = np.clip(row, 0, len(edges) - 1)
    inside = (row >= 0) & (row < len(edges)) & (col >= edges[r, 0] - 1) & (col <= edges[r, 1])
    inside |= (row < 0) & (np.abs(col - reach) <= half + 1)  # between the border run and the border
    band = np.zeros_like(comp)
    band[ys[inside], xs[inside]] = True
    return band
