"""Camera motion and scene cuts from the background, frame to frame (OpenCV).

Corners on the previous frame's background (instrument and needle pixels excluded,
dilated, when masks are given) are tracked into the frame with pyramidal Lucas-Kanade
and checked by tracking back; a RANSAC homography through them is the background's
motion. With intrinsics K the homography of a pure turn is K R K^-1, so R (and the
angle) follows from K^-1 H K. A cut is a frame whose background cannot be followed from
the previous one: few tracks survive, few agree on one motion, or the colours change.

`camera_motion.json` (written by `write_camera_motion` into an episode folder):

    {"video", "start", "end", "camera_given": bool, "thresholds": {...},
     "frames": [{"frame": 0, "shift_px", "rotation_deg" (with a camera), "moved", "cut",
                 "tracked", "inlier_ratio", "histogram_distance"}, ...],
     "moved_frames": [...], "cuts": [...]}

`frame` counts from the episode's first frame, like masks/ and poses.json.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.files import write_json
from surgvil_label.video.camera import Camera
from surgvil_label.video.io import read_frames

# Same threshold as the synthetic ground truth (synth/camera_path.py): a turn above
# 0.2 deg since the previous frame is 0.3% of the width at a 60 deg field of view,
# above the tissue's own breathing (< 0.5 px per frame) and the fit's noise.
MOVED_DEG = 0.2
# Without intrinsics: the same turn as a median shift, as a fraction of the image width.
MOVED_SHIFT_FRACTION = 0.003
MAX_CORNERS = 400
# goodFeaturesToTrack's quality is relative to the frame's strongest corner; one glint on
# wet, blurred tissue would otherwise leave too few corners: the tracking check below
# drops the weak corners that do not track.
CORNER_QUALITY = 0.001
# Forward-backward tracking error above this (px at 320 px width, scaled) is a lost track.
MAX_FB_ERROR_PX = 1.0
# Inlier tolerance at 320 px width, scaled. Weak corners track to ~0.5 px, so 0.6 px
# flagged real motion as cuts; the price of 1.5 px is that static pixels (a tissue flap)
# pass as inliers of a turn under ~0.3 deg and damp its estimate by ~10-30%.
RANSAC_PX = 1.5
# A cut: after a cut nothing tracks back consistently. Between real consecutive frames
# of these clips over 60% of the tracks survive and over 80% of those are inliers.
MIN_TRACKED_FRACTION = 0.25
MIN_INLIER_RATIO = 0.5
# Bhattacharyya distance of background hue-saturation histograms: ~0.05 between
# consecutive frames, 0.3 and more between different tissue, smoke included.
CUT_HISTOGRAM_DISTANCE = 0.35
# Lost tracks alone also happen in a fast shake (weak corners blur away): a cut needs
# the colours to change too, by more than consecutive frames ever do (max seen 0.13).
CUT_HISTOGRAM_SUPPORT = 0.18
MIN_CORNERS = 15  # fewer corners (smoke, a blank frame): trust the histogram alone
MASK_DILATION = 0.02  # of the width: tool edges and motion blur carry no background

Progress = Callable[[int, int], None]


def camera_motion(video_path: str | Path, start: int = 0, end: int | None = None, masks_dir: str | Path | None = None,
                  progress: Progress | None = None, *, camera: Camera | None = None) -> list[dict]:
    """Per frame of [start, end): {"frame", "shift_px", "rotation_deg" (if camera), "moved", "cut", ...}.

    Frame 0 of the range has nothing before it: shift 0, not moved, not a cut. A cut
    frame is never "moved" (the motion across a cut means nothing). `masks_dir` holds
    the episode's label masks (000000.png = frame `start`; labels 1 and 2 are excluded).
    `camera` gives K, distortion ignored (the turn is small between frames).
    """
    results, previous = [], None
    total = None if end is None else end - start
    for i, rgb in enumerate(read_frames(video_path, start, end)):
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
        background = _background_mask(masks_dir, i, gray.shape)
        current = (gray, hsv, background)
        if previous is None:
            entry = {"frame": 0, "shift_px": 0.0, "moved": False, "cut": False, "tracked": 0, "inlier_ratio": 1.0,
                     "histogram_distance": 0.0}
            if camera is not None:
                entry["rotation_deg"] = 0.0
        else:
            entry = {"frame": i, **_step(previous, current, camera)}
        results.append(entry)
        previous = current
        if progress:
            progress(i + 1, total or i + 1)
    return results


def _background_mask(masks_dir, i: int, shape) -> np.ndarray:
    """uint8 (H, W): 255 where the background may carry features."""
    mask = np.full(shape, 255, np.uint8)
    if masks_dir is None:
        return mask
    labels = cv2.imread(str(Path(masks_dir) / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    if labels is None:
        return mask
    if labels.ndim == 3:
        labels = labels[..., 0]
    radius = max(2, round(MASK_DILATION * shape[1]))
    tool = cv2.dilate((labels > 0).astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1,) * 2))
    mask[tool > 0] = 0
    return mask


def _step(previous, current, camera: Camera | None) -> dict:
    """Motion from the previous frame to the current one (both (gray, hsv, mask))."""
    (gray0, hsv0, mask0), (gray1, hsv1, mask1) = previous, current
    width = gray0.shape[1]
    scale = width / 320  # thresholds are set at 320 px and scale with the frame
    hist = _histogram_distance(hsv0, mask0 & mask1, hsv1)
    points = cv2.goodFeaturesToTrack(gray0, MAX_CORNERS, CORNER_QUALITY, max(4.0, width / 60), mask=mask0, blockSize=5)
    n = 0 if points is None else len(points)
    out = {"shift_px": 0.0, "tracked": 0, "inlier_ratio": 0.0, "histogram_distance": hist}
    H = None
    if n >= MIN_CORNERS:
        p0, p1 = _track(gray0, gray1, points, MAX_FB_ERROR_PX * scale)
        keep = mask1[np.clip(p1[:, 1].round().astype(int), 0, gray1.shape[0] - 1),
                     np.clip(p1[:, 0].round().astype(int), 0, width - 1)] > 0
        p0, p1 = p0[keep], p1[keep]
        out["tracked"] = len(p0)
        if len(p0) >= 8:
            H, inliers = cv2.findHomography(p0, p1, cv2.RANSAC, RANSAC_PX * scale)
            inliers = inliers.ravel().astype(bool) if inliers is not None else np.zeros(len(p0), bool)
            out["inlier_ratio"] = float(inliers.mean())
            used = inliers if inliers.any() else np.ones(len(p0), bool)
            out["shift_px"] = float(np.median(np.linalg.norm(p1[used] - p0[used], axis=1)))
    lost = n >= MIN_CORNERS and (out["tracked"] < MIN_TRACKED_FRACTION * n or out["inlier_ratio"] < MIN_INLIER_RATIO)
    cut = bool((lost and hist > CUT_HISTOGRAM_SUPPORT) or hist > CUT_HISTOGRAM_DISTANCE)
    if camera is not None:
        out["rotation_deg"] = _rotation_deg(p0[used], p1[used], camera) if H is not None and not cut else 0.0
        moved = out["rotation_deg"] > MOVED_DEG
    else:
        moved = out["shift_px"] > MOVED_SHIFT_FRACTION * width
    return {**out, "moved": bool(moved and not cut), "cut": cut}


def _track(gray0, gray1, points, max_error: float) -> tuple[np.ndarray, np.ndarray]:
    """Tracks (N, 1, 2) corners forward and back; returns the consistent pairs (M, 2) each."""
    params = dict(winSize=(21, 21), maxLevel=3, criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
    p1, ok1, _ = cv2.calcOpticalFlowPyrLK(gray0, gray1, points, None, **params)
    back, ok2, _ = cv2.calcOpticalFlowPyrLK(gray1, gray0, p1, None, **params)
    error = np.linalg.norm((back - points).reshape(-1, 2), axis=1)
    good = (ok1.ravel() == 1) & (ok2.ravel() == 1) & (error < max_error)
    return points.reshape(-1, 2)[good], p1.reshape(-1, 2)[good]


def _histogram_distance(hsv0, mask, hsv1) -> float:
    """Bhattacharyya distance of hue-saturation histograms over the shared background."""
    mask = mask if np.count_nonzero(mask) > 0.05 * mask.size else None
    h0, h1 = (cv2.calcHist([hsv], [0, 1], mask, [30, 32], [0, 180, 0, 256]) for hsv in (hsv0, hsv1))
    return float(cv2.compareHist(h0, h1, cv2.HISTCMP_BHATTACHARYYA))


def _rotation_deg(p0: np.ndarray, p1: np.ndarray, camera: Camera) -> float:
    """Angle of the camera turn that best maps the rays of p0 onto those of p1 (N, 2 px), degrees.

    A pure turn maps pixels by K R K^-1; fitting R (3 parameters, Kabsch on unit rays)
    instead of reading it off the 8-parameter homography keeps a few tracks on a small
    patch of tissue from inventing perspective, and so turns.
    """
    K_inv = np.linalg.inv(camera.K)
    rays0, rays1 = (K_inv @ np.column_stack([p, np.ones(len(p))]).T for p in (p0, p1))
    rays0, rays1 = rays0 / np.linalg.norm(rays0, axis=0), rays1 / np.linalg.norm(rays1, axis=0)
    U, _, Vt = np.linalg.svd(rays1 @ rays0.T)  # R = argmin sum |R r0 - r1|^2
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return math.degrees(float(np.linalg.norm(cv2.Rodrigues(R)[0])))


def write_camera_motion(folder: str | Path, progress: Progress | None = None, masks: Path | None = None) -> Path:
    """Estimates the episode's camera motion and writes `camera_motion.json` into `folder`.

    The frame range comes from `episode.json` (video, start, end); without one, a
    synthetic episode's `video.mp4` is taken whole. `camera.json` is used where present,
    and the label masks in `masks` (default: `masks/` where present) mark what is not background.
    """
    folder = Path(folder)
    if (folder / "episode.json").exists():
        episode = json.loads((folder / "episode.json").read_text())
        video, start, end = Path(episode["video"]), int(episode["start"]), episode.get("end")
    elif (folder / "video.mp4").exists():
        video, start, end = folder / "video.mp4", 0, None
    else:
        raise ValueError(f"{folder}: no episode.json (or video.mp4); create the episode with `surgvil-label label`")
    camera = Camera.load(folder / "camera.json") if (folder / "camera.json").exists() else None
    if masks is None and (folder / "masks").is_dir():
        masks = folder / "masks"
    frames = camera_motion(video, start, end, masks, progress, camera=camera)
    document = {
        "video": str(video), "start": start, "end": start + len(frames), "camera_given": camera is not None,
        "thresholds": {"moved_deg": MOVED_DEG, "moved_shift_fraction": MOVED_SHIFT_FRACTION,
                       "min_tracked_fraction": MIN_TRACKED_FRACTION, "min_inlier_ratio": MIN_INLIER_RATIO,
                       "cut_histogram_distance": CUT_HISTOGRAM_DISTANCE,
                       "cut_histogram_support": CUT_HISTOGRAM_SUPPORT},
        "frames": frames,
        "moved_frames": [f["frame"] for f in frames if f["moved"]],
        "cuts": [f["frame"] for f in frames if f["cut"]],
    }
    path = folder / "camera_motion.json"
    write_json(path, document)
    return path
