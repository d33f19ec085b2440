"""Pinhole camera intrinsics in the `camera.json` format of DESIGN.md (OpenCV convention)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from surgvil_label.files import write_json


@dataclass(frozen=True)
class Camera:
    """Intrinsics of an OpenCV camera (x right, y down, z forward), pixels.

    `dist` holds OpenCV's (k1, k2, p1, p2, k3); frames are undistorted before fitting, so
    `project` is the pinhole model.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    def __post_init__(self):
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"camera size must be positive, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"focal lengths must be positive pixels, got fx={self.fx}, fy={self.fy}")
        if len(self.dist) != 5:
            raise ValueError(f"dist must be [k1, k2, p1, p2, k3], got {len(self.dist)} values")
        object.__setattr__(self, "dist", tuple(float(d) for d in self.dist))

    @classmethod
    def from_fov(cls, width: int, height: int, horizontal_fov_deg: float = 60.0) -> Camera:
        """A centred, undistorted camera with the given horizontal field of view."""
        f = 0.5 * width / math.tan(math.radians(horizontal_fov_deg) / 2)
        return cls(width, height, f, f, width / 2 - 0.5, height / 2 - 0.5)

    @classmethod
    def from_dict(cls, d: dict) -> Camera:
        missing = {"width", "height", "fx", "fy", "cx", "cy"} - d.keys()
        if missing:
            raise ValueError(f"camera: missing {', '.join(sorted(missing))}")
        return cls(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                   float(d["cx"]), float(d["cy"]), tuple(d.get("dist", (0.0,) * 5)))

    @classmethod
    def load(cls, path: str | Path) -> Camera:
        return cls.from_dict(json.loads(Path(path).read_text()))

    def to_dict(self) -> dict:
        d = asdict(self)
        d["dist"] = list(self.dist)
        return d

    def save(self, path: str | Path) -> None:
        write_json(path, self.to_dict())

    @property
    def K(self) -> np.ndarray:
        """(3, 3) intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_camera: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3), metres; z must be > 0."""
        p = np.asarray(points_camera, dtype=float)
        return np.stack([self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], axis=1)


def undistorter(camera: Camera):
    """f(image, interpolation=cv2.INTER_LINEAR) removing lens distortion; the identity without any.

    Undistorted images keep the same K, so poses fitted on them project with K alone.
    """
    import cv2

    if not any(camera.dist):
        return lambda image, interpolation=None: image
    maps = cv2.initUndistortRectifyMap(camera.K, np.array(camera.dist), None, camera.K, (camera.width, camera.height),
                                       cv2.CV_32FC1)
    return lambda image, interpolation=cv2.INTER_LINEAR: cv2.remap(image, *maps, interpolation)
