"""Fitting an instrument to every frame of an episode.

The first frame with a visible tool is found from hypotheses (`initial.py`); from then on
frames go in windows, each frame starting from the last fitted pose moved on at the last
velocity, and the window's frames are optimised together. Frames whose tool is absent are
skipped (their pose is held and flagged), so they never pull on their neighbours. A scene
cut starts afresh: no window spans it and nothing is carried across it. A window that
explains its frames much worse than the shot's best did is fitted afresh too, as is one
that shows the wrist again after an occlusion: from a first frame's search and from the
last pose held without the grid search, each kept where it does better; so is one whose
frames are explained better with a blade swung back onto the blades seen
(`search.blade_swings`). A shot's first windows, and those before a kept
fresh search, are also fitted backwards from the frames after them, each kept where that
explains it better.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Iterable
from dataclasses import dataclass, field, fields

import numpy as np
import torch

from surgvil_label.instruments import Instrument
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.frames import roll_of, shaft_frames
from surgvil_label.pose.initial import fit_first_frame
from surgvil_label.pose.optimize import Solution, refine
from surgvil_label.pose.quality import FrameFit, frame_fits, held_absent
from surgvil_label.pose.search import blade_swings, frame_loss, losses_in_every_crop, search_around
from surgvil_label.pose.shaft import ShaftAxis, shaft_axis_from_mask
from surgvil_label.pose.targets import FrameViews, build_targets, frame_intrinsics
from surgvil_label.video import Camera

Progress = Callable[[int, int], None]
# A window whose median image loss is this far above the shot's best so far has probably
# slid into a wrong basin (the roll drifting while the wrist joints make up for it): the
# search of a first frame is tried on it, and kept where it explains the window better.
DRIFT_RATIO = 1.3
# The first frame's search can pick a wrong basin that tracking leaves only frames later,
# once the motion shows the wrist better (held-out 700001: the yaw 30 deg off for 12
# frames; 700101: yaw and jaw off for 14), and a window searched afresh after drifting
# leaves behind the windows that drifted into it. The two windows before either are fitted
# again backwards, from the frames after them: development rotation 2.27 -> 1.95 deg.
BACKWARD_WINDOWS = 2
# While the wrist is hidden (behind another instrument, past the frame's edge) nothing
# holds roll, wrist and jaws but the motion before, and the pose that comes out of the
# occlusion can sit in a wrong basin whose loss is no higher than the shot's best. A
# window whose wrist is seen again (median share at least WRIST_SEEN_AGAIN) after one that
# hardly showed it (below WRIST_HIDDEN) is therefore searched afresh too.
WRIST_HIDDEN, WRIST_SEEN_AGAIN = 0.3, 0.6
# A fit can swing one blade open along the line of sight to cover a mask's rounded corners,
# the wrist's yaw making up for it (`search.blade_swings`); tracking keeps that basin. A
# window whose frames are mostly explained better by a swing back, unrefined, by more than
# this share of their loss, is fitted again from the swings. Any gain at all (0) against 1 %:
# 12 development episodes from predicted masks 3.99 -> 3.39 deg, at 10-35 % more time.
SWING_MARGIN = 0.0
# Where another instrument is in view, a swing whose loss another opening of the same side
# matches to this share has put its blade behind it, where nothing is seen: its gain is
# only the blade taken out of view, and it is not counted. Two-tool 600103, frames 28-31:
# openings of 36, 52 and 64 deg within 5e-5 of each other, 0.2 % below the fitted 23 deg
# (truth 21). Blades swung past the frame's edge or behind the tool itself still count:
# leaving those out too took single-tool 600102 from 2.77 to 6.15 deg.
SWING_TIE = 1e-4


@dataclass
class EpisodeFit:
    frames: list[FrameFit] = field(default_factory=list)
    seconds: float = 0.0


def fit_episode(instrument: Instrument, camera: Camera, frames: Iterable[tuple[np.ndarray, np.ndarray]],
                total: int, config: FitConfig = FitConfig(), progress: Progress | None = None,
                cuts: Collection[int] = ()) -> EpisodeFit:
    """Fits every (rgb (H, W, 3) uint8, tool mask (H, W) bool[, hidden (H, W) bool]); `total` frames are expected.

    `hidden`: pixels of other instruments, which may cover the tool (ignored by the loss).

    `cuts`: indices of frames that start a new shot (the tool's motion does not go on across them).
    """
    started = time.perf_counter()
    tracker = _Tracker(instrument, camera, config)
    result = EpisodeFit()
    window: list[FrameViews] = []
    for index, (rgb, tool, *hidden) in enumerate(frames):
        if index in cuts:
            if window:
                _record(result.frames, *tracker.fit_window(window))
                window = []
            tracker.history = []  # the next frame with a tool is found from hypotheses again
        window.append(FrameViews(index, rgb, tool, config.frame_downscale, *hidden, edge_px=tracker.mask_edge_px))
        if len(window) == config.window:
            _record(result.frames, *tracker.fit_window(window))
            window = []
            if progress:
                progress(len(result.frames), total)
    if window:
        _record(result.frames, *tracker.fit_window(window))
    if progress:
        progress(len(result.frames), total)
    result.frames = _fill_unfitted(result.frames, cuts)
    result.seconds = time.perf_counter() - started
    return result


def _record(frames: list, fits: list, revised: list[FrameFit]) -> None:
    """Appends a window's fits (frame `index` at position `index`) and puts refitted earlier frames in place."""
    frames += fits
    for fit in revised:
        frames[fit.index] = fit


def _fill_unfitted(frames: list, cuts: Collection[int]) -> list[FrameFit]:
    """Unfitted frames (no tool) hold the shot's previous fitted pose, or before the shot's first one
    that one, flagged absent; a shot without any tool holds a neighbouring shot's pose."""
    if all(f is None for f in frames):
        raise ValueError("no frame shows the tool: check that the masks mark it with 1 (or 255)")
    bounds = sorted({0, len(frames), *(c for c in cuts if 0 < c < len(frames))})
    by_shot = [f for a, b in zip(bounds, bounds[1:]) for f in _held(frames[a:b], a)]
    return _held(by_shot, 0)


def _held(frames: list, offset: int) -> list:
    first = next((f for f in frames if f is not None), None)
    if first is None:
        return list(frames)
    out, last = [], first
    for i, f in enumerate(frames):
        last = f or last
        out.append(f or held_absent(last, offset + i))
    return out


class _Tracker:
    """Carries the fitted motion from window to window."""

    def __init__(self, instrument: Instrument, camera: Camera, config: FitConfig):
        self.instrument, self.camera, self.config = instrument, camera, config
        self.frame_K = frame_intrinsics(camera, config.frame_downscale)
        # None: no note to say the masks are a segmenter's
        self.mask_edge_px, self.follow_tilt = config.mask_edge_px or 0.0, config.follow_axis_tilt is not False
        self.history: list[tuple[torch.Tensor, torch.Tensor]] = []  # fitted (T_camera_shaft, joints)
        self.reference_loss: float | None = None  # the shot's best window image loss
        # The last fitted windows (views, present, solution) not yet fitted backwards, at most BACKWARD_WINDOWS.
        self.recent: list[tuple[list[FrameViews], list[FrameViews], Solution]] = []
        self.opening = False  # whether the shot's first windows are still to be fitted backwards
        self.axes: dict[int, ShaftAxis | None] = {}  # each frame's shaft axis, by frame index
        self.wrist_seen = 1.0  # the median share of the wrist the last window showed

    def fit_window(self, views: list[FrameViews]) -> tuple[list[FrameFit | None], list[FrameFit]]:
        """The window's fits (None before the episode's first tool), and earlier frames fitted again."""
        present = [v for v in views if v.tool_pixels >= self.config.min_tool_pixels]
        if present and not self.history:
            present = self._start(present)
            self.reference_loss, self.recent, self.opening, self.wrist_seen = None, [], True, 1.0
        solution, revised = None, []
        if present:
            solution = self._refined(present)
            searched_afresh = False
            drifted = self._drifted(solution)  # (which also keeps the shot's best loss)
            # A window whose wrist is hidden gives a fresh search nothing to go by: it waits
            # for the wrist to be seen again.
            if (drifted and not self._wrist_hidden(solution)) or self._wrist_seen_again(solution):
                tracked, solution = solution, self._recovered(present, solution, drifted)
                searched_afresh = solution is not tracked
            if not searched_afresh:
                tracked, solution = solution, self._swung(present, solution)
                searched_afresh = solution is not tracked
            # Where a fresh search was kept, the windows before it had drifted too.
            if searched_afresh or (self.opening and len(self.recent) == BACKWARD_WINDOWS):
                revised, self.recent, self.opening = self._backwards(solution), [], False
            self.recent = (self.recent + [(views, present, solution)])[-BACKWARD_WINDOWS:]
            self.wrist_seen = float(solution.wrist_seen.median())
            self.history += list(zip(solution.T_camera_shaft, solution.joints))
            self.history = self.history[-3:]
        return frame_fits(self.instrument, self.camera, views, present, solution, self.config), revised

    def _backwards(self, after: Solution) -> list[FrameFit]:
        """The recent windows fitted again in reverse, from the window `after` them.

        Each is kept where it explains its frames better, and the sweep goes on from
        whichever is kept: a window the backward track does not improve can still lead into
        an earlier one the first frame's search got wrong (held-out 700100: frames 0-7).
        """
        tracked, revised = self.history, []
        self.history = _reversed_history(after)
        for views, present, forward in reversed(self.recent):
            kept = _reversed(self._refined(present[::-1]))
            if self._explains_better(present, kept, forward):
                self.reference_loss = min(self.reference_loss, self._image_loss(kept))
                revised += frame_fits(self.instrument, self.camera, views, present, kept, self.config)
            else:
                kept = forward
            self.history = _reversed_history(kept)
        self.history = tracked
        return revised

    def _refined(self, present: list[FrameViews]) -> Solution:
        return self._refined_from(present, *self._searched_starts(present))

    def _refined_from(self, present: list[FrameViews], T0: torch.Tensor, q0: torch.Tensor) -> Solution:
        tool = self.instrument.tool_pose(T0, q0).cpu().numpy()
        targets = build_targets(present, tool, self.camera, self.frame_K, self.config.crop_size, self.config.device)
        return refine(self.instrument, T0, q0, targets, self.config, self.config.iterations, self._anchors())

    def _drifted(self, solution: Solution) -> bool:
        loss = self._image_loss(solution)
        if self.reference_loss is None or loss < self.reference_loss:
            self.reference_loss = loss
        return loss > DRIFT_RATIO * self.reference_loss

    def _wrist_hidden(self, solution: Solution) -> bool:
        return float(solution.wrist_seen.median()) < WRIST_HIDDEN

    def _wrist_seen_again(self, solution: Solution) -> bool:
        return self.wrist_seen < WRIST_HIDDEN and float(solution.wrist_seen.median()) >= WRIST_SEEN_AGAIN

    def _recovered(self, present: list[FrameViews], solution: Solution, drifted: bool) -> Solution:
        """The window fitted again from the last pose held (`_held_starts`) and from its last frame's
        first-frame search; whichever explains it best of the three is kept.

        `drifted`: searched because its loss rose (not only because its wrist is seen again).
        """
        tracked, view = self.history, present[-1]
        held = self._refined_from(present, *self._held_starts(present))
        if self._explains_better(present, held, solution):
            solution = held
        axis = self._axis(view)
        # A shaft does not turn round within a window: an axis pointing the other way has
        # taken the wrong end for the wrist (one hidden by another instrument, say).
        if axis is not None and _along(axis, solution.T_camera_shaft[-1]):
            # Without the scissors' twin (`initial._twin_of_best`): mid-shot, beside another
            # instrument, its lower loss was more often wrong than right (4 development
            # two-tool scissors episodes: rotation p90 50 -> 172 deg with it).
            first = fit_first_frame(self.instrument, axis, view, self.camera, self.frame_K, self.config, twin=False)
            self.history = [(first.T_camera_shaft[0], first.joints[0])]
            again = self._refined(present)
            if self._explains_better(present, again, solution):
                self.reference_loss = min(self.reference_loss, self._image_loss(again))
                return again
        self.history = tracked
        if drifted:  # the loss rose with the scene, not by drift: that level is the shot's new normal
            self.reference_loss = self._image_loss(solution)
        return solution

    def _swung(self, present: list[FrameViews], solution: Solution) -> Solution:
        """The window fitted again from its frames' better blade swings, if that explains it better."""
        starts = self._better_swings(present, solution)
        if starts is None:
            return solution
        again = self._refined_from(present, solution.T_camera_shaft, starts)
        if self._explains_better(present, again, solution):
            self.reference_loss = min(self.reference_loss, self._image_loss(again))
            return again
        return solution

    def _better_swings(self, present: list[FrameViews], solution: Solution) -> torch.Tensor | None:
        """Each frame's joints (B, 3): its best blade swing (`search.blade_swings`) where that explains
        the frame better, unrefined, by SWING_MARGIN, else its own; None where most frames have none."""
        T, q = solution.T_camera_shaft, solution.joints
        tool = self.instrument.tool_pose(T, q).cpu().numpy()
        jaw_high = self.instrument.joint_limits["jaw"][1]
        ratios, starts = [], []
        for k, view in enumerate(present):
            targets = build_targets([view], tool[k : k + 1], self.camera, self.frame_K, self.config.crop_size,
                                    self.config.device)
            joints = self.instrument.clamp_joints(torch.cat([q[k : k + 1], blade_swings(q[k], jaw_high)]))
            loss = frame_loss(self.instrument, T[k].expand(len(joints), 4, 4), joints, targets, self.config)
            swings = loss[1:]
            if view.hidden is not None and view.hidden.any():  # another instrument may hide a blade
                swings = _seen(swings)
            best = int(torch.argmin(swings)) + 1
            ratios.append(float(swings[best - 1] / loss[0]))
            starts.append(joints[best] if ratios[-1] < 1 - SWING_MARGIN else q[k])
        return torch.stack(starts) if np.median(ratios) < 1 - SWING_MARGIN else None

    def _explains_better(self, present: list[FrameViews], candidate: Solution, incumbent: Solution) -> bool:
        """Whether `candidate` explains the window's frames better than `incumbent`: the lower median
        over the frames of the loss in both solutions' wrist crops (`search.losses_in_every_crop`)."""
        mine, theirs = losses_in_every_crop(self.instrument, present, (candidate, incumbent), self.camera,
                                            self.frame_K, self.config)
        return float(mine.median()) < float(theirs.median())

    def _image_loss(self, solution: Solution) -> float:
        """Median over the window of the loss without its temporal term."""
        loss = self.config.dice_weight * solution.dice + self.config.ssim_weight * (1 - solution.ssim)
        return float(loss.median())

    def _start(self, present: list[FrameViews]) -> list[FrameViews]:
        """Finds the first frame by hypotheses; returns the frames still to fit."""
        for k, view in enumerate(present):
            axis = self._axis(view)
            if axis is None:
                continue
            first = fit_first_frame(self.instrument, axis, view, self.camera, self.frame_K, self.config)
            # The first frame is refined again inside its window, from its own solution.
            self.history = [(first.T_camera_shaft[0], first.joints[0])]
            return present[k:]
        return []

    def _searched_starts(self, views: list[FrameViews]) -> tuple[torch.Tensor, torch.Tensor]:
        """Each frame's start: the previous frame's pose, moved onto this frame's shaft axis and
        improved by a local grid search (`search.py`), so a fast gesture does not lose the wrist.

        Held, not extrapolated: a velocity of roll or of the wrist joints would carry any
        drift along directions the silhouette barely constrains.
        """
        T, q = self.history[-1]
        starts = []
        for view in views:
            T = self._onto_shaft_axis(view, T)
            tool = self.instrument.tool_pose(T[None], q[None]).cpu().numpy()
            coarse, fine = (build_targets([view], tool, self.camera, self.frame_K, size, self.config.device)
                            for size in (self.config.crop_size // 2, self.config.crop_size))
            T, q = search_around(self.instrument, T, q, coarse, fine, self.config)
            starts.append((T, q))
        return torch.stack([t for t, _ in starts]), torch.stack([j for _, j in starts])

    def _held_starts(self, views: list[FrameViews]) -> tuple[torch.Tensor, torch.Tensor]:
        """Each frame's start without the grid search: the last fitted pose, moved onto the frame's
        shaft axis, its roll and joints held.

        Where another instrument hides part of one blade, the grid search can fold the jaw
        shut onto the other (`search._closing_steps`), and a first-frame search beside
        another instrument can miss the open jaw too: two-tool 600101, frames 16-33, with
        88-97 % of the wrist seen, were fitted 24-43 deg off with the jaw 0-19 deg against
        a true 60-71, though the truth's loss there is 20-30 % lower.
        """
        T, q = self.history[-1]
        return torch.stack([self._onto_shaft_axis(view, T) for view in views]), q.expand(len(views), 3).clone()

    def _axis(self, view: FrameViews) -> ShaftAxis | None:
        # Each frame's axis is wanted again by the backward sweeps and fresh searches.
        if view.index not in self.axes:
            self.axes[view.index] = shaft_axis_from_mask(view.tool, self.camera.K, hidden=view.hidden,
                                                         edge_px=self.mask_edge_px)
        return self.axes[view.index]

    def _onto_shaft_axis(self, view: FrameViews, T: torch.Tensor) -> torch.Tensor:
        """A shaft pose (4, 4) moved onto the shaft axis this frame's mask shows, roll kept.

        From true masks the closed-form axis is good to a fraction of a millimetre and a
        degree, far better than a prediction across a fast move. From a segmenter's, its
        tilt is often degrees off: there the pose keeps its own tilt, turned onto the axis's
        image line (`FitConfig.follow_axis_tilt`). Where another instrument hides the tube's
        end, the pose keeps its place along the axis, but no nearer than the end seen.
        """
        axis = self._axis(view)
        T_np = T[None].cpu().numpy().astype(float)
        if axis is None or not _along(axis, T):
            return T
        origin = axis.origin
        if not axis.end_seen:
            origin = origin + max(0.0, (T_np[0, :3, 3] - origin) @ axis.direction) * axis.direction
        if not self.follow_tilt:
            axis = axis.with_tilt_of(T_np[0, :3, 2])
        moved = shaft_frames(origin[None], axis.direction[None], roll_of(T_np))[0]
        return torch.as_tensor(moved, device=T.device, dtype=T.dtype)

    def _anchors(self) -> torch.Tensor | None:
        if len(self.history) < 2:
            return None
        T = torch.stack([t for t, _ in self.history[-2:]])
        q = torch.stack([q for _, q in self.history[-2:]])
        return self.instrument.tool_pose(T, q)


def _seen(swing_losses: torch.Tensor) -> torch.Tensor:
    """The swings' losses (2 * S,), inf where another opening of the same side ties with it (SWING_TIE)."""
    sides = swing_losses.view(2, -1)
    tied = ((sides[:, :, None] - sides[:, None, :]).abs() <= SWING_TIE * sides[:, :, None]).sum(-1) > 1
    return sides.masked_fill(tied, float("inf")).view(-1)


def _reversed(solution: Solution) -> Solution:
    return Solution(*(getattr(solution, f.name).flip(0) for f in fields(Solution)))


def _reversed_history(solution: Solution) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """A tracker's history for fitting backwards into the frames before `solution`'s: its first two, latest first."""
    return [(solution.T_camera_shaft[k], solution.joints[k]) for k in range(min(2, len(solution.loss)))][::-1]


def _along(axis: ShaftAxis, T_camera_shaft: torch.Tensor) -> bool:
    """Whether the axis points nearly the way a shaft pose's z does (within about 25 deg)."""
    return float(axis.direction @ T_camera_shaft[:3, 2].cpu().numpy().astype(float)) > 0.9
