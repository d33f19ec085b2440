"""Depth calibration from episodes with ground truth (synthetic episodes)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from surgvil_label.pose.calibration import fit_depth_calibration, save_depth_calibration
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import fit_video, load_camera


def calibrate_from_episodes(instrument: str, episodes: list[Path], device: str = "cpu", progress=None,
                            out: Path | None = None) -> tuple[Path, dict]:
    """Fits each episode without calibration, regresses ground-truth depth on fitted depth, stores it.

    The calibration goes into the instrument's folder, where fitting finds it, unless `out` is given.
    """
    z_est, z_gt = [], []
    for episode in episodes:
        gt_path = episode / "gt.json"
        if not gt_path.exists():
            raise ValueError(f"{episode}: no gt.json; depth calibration needs episodes with ground truth")
        gt = json.loads(gt_path.read_text())
        if gt["instrument"] != instrument:
            raise ValueError(f"{episode}: an episode of {gt['instrument']!r}, not {instrument!r}")
        poses = fit_video(episode / "video.mp4", instrument, load_camera(episode / "camera.json"), episode / "masks",
                          config=FitConfig(device=device), calibrate_depth=False, progress=progress)
        for fitted, truth in zip(poses["frames"], gt["frames"]):
            if fitted["confidence"] > 0.5:
                z_est.append(fitted["T_camera_tool"][2][3])
                z_gt.append(truth["T_camera_tool"][2][3])
    calibration, report = fit_depth_calibration(np.array(z_est), np.array(z_gt))
    path = save_depth_calibration(instrument, calibration, report, [str(e.name) for e in episodes], out)
    return path, {"a": calibration.a, "b": calibration.b, **report}
