"""Affine depth calibration z_gt = a z_est + b, per instrument, applied along the viewing ray.

Moving a pose along the ray through its tool origin changes its depth and keeps where
the origin projects in the image: the fit is sure of that, less of the depth.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from surgvil_label.files import write_json
from surgvil_label.instruments.model import INSTRUMENTS_DIR

FILE_NAME = "depth_calibration.json"
MIN_DEPTH_SPAN = 0.02  # metres of fitted depths needed to fit a slope, not only an offset


@dataclass(frozen=True)
class DepthCalibration:
    a: float = 1.0
    b: float = 0.0  # metres

    def apply(self, T_camera_shaft: np.ndarray, T_camera_tool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Both poses (4, 4) moved together along the ray through the tool origin."""
        origin = T_camera_tool[:3, 3]
        z = origin[2]
        shift = origin * ((self.a * z + self.b) / z - 1.0)
        shaft, tool = T_camera_shaft.copy(), T_camera_tool.copy()
        shaft[:3, 3] += shift
        tool[:3, 3] += shift
        return shaft, tool


def fit_depth_calibration(z_est: np.ndarray, z_gt: np.ndarray) -> tuple[DepthCalibration, dict]:
    """Least-squares a, b from paired depths (N,), metres; returns it and its residuals.

    Over a narrow range of depths the slope is noise: below MIN_DEPTH_SPAN only the
    offset is fitted (a = 1).
    """
    if len(z_est) < 2:
        raise ValueError(f"depth calibration needs at least 2 fitted frames with ground truth, got {len(z_est)}")
    if np.ptp(z_est) >= MIN_DEPTH_SPAN:
        A = np.stack([z_est, np.ones_like(z_est)], axis=1)
        (a, b), *_ = np.linalg.lstsq(A, z_gt, rcond=None)
    else:
        a, b = 1.0, float(np.mean(z_gt - z_est))
    calibration = DepthCalibration(float(a), float(b))
    report = {
        "frames": int(len(z_est)),
        "depth_span_m": float(np.ptp(z_est)),
        "rmse_before_m": float(np.sqrt(np.mean((z_est - z_gt) ** 2))),
        "rmse_after_m": float(np.sqrt(np.mean((a * z_est + b - z_gt) ** 2))),
    }
    return calibration, report


def calibration_path(instrument: str) -> Path:
    return INSTRUMENTS_DIR / instrument / FILE_NAME


def load_depth_calibration(instrument: str) -> DepthCalibration:
    """The instrument's stored calibration, or the identity when none is stored."""
    path = calibration_path(instrument)
    if not path.exists():
        return DepthCalibration()
    d = json.loads(path.read_text())
    return DepthCalibration(float(d["a"]), float(d["b"]))


def save_depth_calibration(instrument: str, calibration: DepthCalibration, report: dict, episodes: list[str],
                           path: Path | None = None) -> Path:
    path = path or calibration_path(instrument)
    write_json(path, {"a": calibration.a, "b": calibration.b, **report, "episodes": episodes})
    return path
