"""Fitting one video's frame range from files, and writing its `poses.json`."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.files import write_json
from surgvil_label.instruments import load_instrument
from surgvil_label.labels import OTHER_INSTRUMENT, TOOL_VALUES, segmenter_note
from surgvil_label.pose.calibration import DepthCalibration, load_depth_calibration
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.fit import EpisodeFit, Progress, fit_episode
from surgvil_label.pose.quality import LOW_CONFIDENCE
from surgvil_label.video import Camera, probe_video, read_frames, undistorter


def load_camera(path: str | Path) -> Camera:
    try:
        return Camera.load(path)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: unreadable camera file ({e}); give JSON with width, height, fx, fy, cx, cy and dist") from None


def mask_files(masks: str | Path, start: int, end: int, size: tuple[int, int]) -> list[Path]:
    """The mask PNGs of frames [start, end), checked for presence and size (width, height).

    A mask folder is made for its frame range: 000000.png is frame `start`.
    """
    masks = Path(masks)
    if not masks.is_dir():
        raise ValueError(f"{masks}: no such folder of masks; segment the video first or point --masks at one")
    files = [masks / f"{i:06d}.png" for i in range(end - start)]
    missing = [f.name for f in files if not f.exists()]
    if missing:
        found = len(list(masks.glob("*.png")))
        raise ValueError(f"{masks}: {len(missing)} of {len(files)} masks missing (first {missing[0]}); "
                         f"expected one PNG per frame, 000000.png ..., found {found}")
    for f in (files[0], files[-1]):
        mask = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
        if mask is None or mask.shape[:2] != (size[1], size[0]):
            shape = "unreadable" if mask is None else f"{mask.shape[1]}x{mask.shape[0]}"
            raise ValueError(f"{f}: {shape}, the video is {size[0]}x{size[1]}; masks must match the video's size")
    return files


def fit_video(video: str | Path, instrument_name: str, camera: Camera, masks: str | Path, *, start: int = 0,
              end: int | None = None, config: FitConfig = FitConfig(), calibrate_depth: bool = True,
              progress: Progress | None = None, cuts: list[int] = ()) -> dict:
    """Fits frames [start, end) of `video` and returns the `poses.json` document.

    `cuts`: frames (counted from `start`) where a new shot begins; each shot is fitted afresh.
    `config.mask_edge_px` and `follow_axis_tilt` None: from the masks' note, where a segmenter made them
    (its edge figure, and its axes' tilt not followed), else 0 and followed.
    """
    instrument = load_instrument(instrument_name)
    info = probe_video(video)
    end = info.frames if end is None else end
    if not 0 <= start < end <= info.frames:
        raise ValueError(f"{video}: frame range [{start}, {end}) is outside the video's {info.frames} frames")
    if (info.width, info.height) != (camera.width, camera.height):
        raise ValueError(f"camera is {camera.width}x{camera.height} but {video} is {info.width}x{info.height}")
    files = mask_files(masks, start, end, (info.width, info.height))
    note = segmenter_note(masks)
    if config.mask_edge_px is None:
        config = replace(config, mask_edge_px=0.0 if note is None else note["tool_edge_px"])
    if config.follow_axis_tilt is None:
        config = replace(config, follow_axis_tilt=note is None)
    calibration = load_depth_calibration(instrument_name) if calibrate_depth else DepthCalibration()
    cuts = sorted(c for c in set(cuts) if 0 < c < end - start)
    fit = fit_episode(instrument, camera, _observations(video, files, camera, start, end), end - start, config, progress,
                      cuts)
    document = poses_document(instrument_name, info.fps, camera, fit, calibration, config, calibrate_depth)
    document["fit"]["cuts"] = cuts
    return document


def _observations(video, files, camera: Camera, start: int, end: int) -> Iterator[tuple[np.ndarray, ...]]:
    """(rgb, tool mask, other instruments' mask) per frame, undistorted when the camera has distortion."""
    undistort = undistorter(camera)
    for rgb, path in zip(read_frames(video, start, end), files):
        labels = undistort(cv2.imread(str(path), cv2.IMREAD_GRAYSCALE), cv2.INTER_NEAREST)
        yield undistort(rgb), np.isin(labels, TOOL_VALUES), labels == OTHER_INSTRUMENT


def poses_document(instrument: str, fps: float, camera: Camera, fit: EpisodeFit, calibration: DepthCalibration,
                   config: FitConfig, calibrated: bool) -> dict:
    frames = []
    for f in fit.frames:
        shaft, tool = calibration.apply(f.T_camera_shaft, f.T_camera_tool)
        tip = f.tip_camera + (tool[:3, 3] - f.T_camera_tool[:3, 3])
        frames.append(replace(f, T_camera_shaft=shaft, T_camera_tool=tool, tip_camera=tip).to_json())
    return {
        "instrument": instrument,
        "fps": fps,
        "camera": camera.to_dict(),
        "frames": frames,
        "low_confidence_frames": [f["index"] for f in frames if LOW_CONFIDENCE in f["flags"]],
        "fit": {
            "seconds": round(fit.seconds, 3),
            "frames_per_second": round(len(frames) / max(fit.seconds, 1e-9), 3),
            "depth_calibration": asdict(calibration) if calibrated else None,
            "config": asdict(config),
        },
    }


def write_poses(path: str | Path, document: dict) -> None:
    write_json(path, document)
