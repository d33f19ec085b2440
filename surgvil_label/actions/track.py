"""The tool's pose sequence of one episode, read from `poses.json`.

Frames: every pose is `T_camera_tool` (tool-frame points into the OpenCV camera frame:
x right, y down, z forward), positions in metres. Quaternions are `wxyz` here, as
everywhere inside the library; only exporters reorder them (`to_xyzw`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

STATE_NAMES = ("x", "y", "z", "qx", "qy", "qz", "qw", "jaw")  # the exported state order


@dataclass(frozen=True)
class PoseTrack:
    """N poses on a regular time grid.

    position (N, 3) m, camera frame; quat_wxyz (N, 4) unit, hemisphere-continuous
    (consecutive quaternions have a non-negative dot product, so interpolation and
    learning see no sign flips); jaw (N,) rad, full opening; confidence (N,) in [0, 1];
    source_index (N,) the episode frame each pose was taken from or nearest to.
    """

    fps: float
    position: np.ndarray
    quat_wxyz: np.ndarray
    jaw: np.ndarray
    confidence: np.ndarray
    source_index: np.ndarray

    def __post_init__(self):
        n = len(self.position)
        shapes = {"position": (n, 3), "quat_wxyz": (n, 4), "jaw": (n,), "confidence": (n,), "source_index": (n,)}
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"PoseTrack.{name}: shape {getattr(self, name).shape}, expected {shape}")
        if n == 0:
            raise ValueError("PoseTrack: no frames")
        if not self.fps > 0:
            raise ValueError(f"PoseTrack.fps must be > 0, got {self.fps}")

    def __len__(self) -> int:
        return len(self.position)

    @property
    def timestamp(self) -> np.ndarray:
        """(N,) seconds from the first pose, on the 1/fps grid."""
        return np.arange(len(self)) / self.fps

    def states(self) -> np.ndarray:
        """(N, 8) float64 `[x, y, z, qx, qy, qz, qw, jaw]` (STATE_NAMES)."""
        return np.concatenate([self.position, to_xyzw(self.quat_wxyz), self.jaw[:, None]], axis=1)


def track_from_poses(document: dict) -> PoseTrack:
    """The track of a `poses.json` document (frames in index order)."""
    frames = sorted(document["frames"], key=lambda f: f["index"])
    if not frames:
        raise ValueError("poses.json has no frames")
    T = np.array([f["T_camera_tool"] for f in frames], dtype=np.float64)
    # The fitted rotations are float32 round trips: scipy projects them back onto SO(3).
    quat = continuous(to_wxyz(Rotation.from_matrix(T[:, :3, :3]).as_quat()))
    return PoseTrack(
        fps=float(document["fps"]),
        position=T[:, :3, 3].copy(),
        quat_wxyz=quat,
        jaw=np.array([f["joints"]["jaw"] for f in frames], dtype=np.float64),
        # Ground truth (gt.json) has no confidence: it is exact.
        confidence=np.array([f.get("confidence", 1.0) for f in frames], dtype=np.float64),
        source_index=np.array([f["index"] for f in frames], dtype=np.int64),
    )


def load_track(path: str | Path) -> PoseTrack:
    """The track of a `poses.json` file, or of the one in an episode folder."""
    path = Path(path)
    path = path / "poses.json" if path.is_dir() else path
    if not path.exists():
        raise ValueError(f"{path.parent}: no poses.json; run `surgvil-label label` on this episode first")
    try:
        return track_from_poses(json.loads(path.read_text()))
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a poses.json document ({e}); label the episode again") from None


def to_xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    return np.asarray(quat_wxyz)[..., [1, 2, 3, 0]]


def to_wxyz(quat_xyzw: np.ndarray) -> np.ndarray:
    return np.asarray(quat_xyzw)[..., [3, 0, 1, 2]]


def rotation(quat_wxyz: np.ndarray) -> Rotation:
    return Rotation.from_quat(to_xyzw(quat_wxyz))


def continuous(quat_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) the same rotations with signs chosen so no consecutive pair has a negative dot product."""
    q = np.array(quat_wxyz, dtype=np.float64)
    if q[0, 0] < 0:
        q[0] = -q[0]
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q
