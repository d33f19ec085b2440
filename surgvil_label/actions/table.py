"""An episode's action labels as a table, and its `actions.parquet` (the actions stage).

Columns, one row per (resampled) frame:
  frame_index   int64    0.. on the output grid
  timestamp     float64  s, frame_index / fps
  source_index  int64    the episode frame nearest to this output frame
  state         8 x float32  [x, y, z, qx, qy, qz, qw, jaw]  (T_camera_tool; m, rad)
  action        8 x float32  [dx, dy, dz, dqx, dqy, dqz, dqw, jaw] (relative.py)
  confidence    float32  in [0, 1], from poses.json
The schema metadata says the quaternion order (x, y, z, w) and the speed factor.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from surgvil_label.actions.relative import ACTION_NAMES, relative_actions
from surgvil_label.actions.resample import DEFAULT_SPEED, resample
from surgvil_label.actions.track import STATE_NAMES, PoseTrack, load_track
from surgvil_label.files import atomic_path


@dataclass(frozen=True)
class EpisodeActions:
    """One episode's labels on the output grid; arrays have one row per output frame."""

    track: PoseTrack  # the resampled poses
    speed: float
    state: np.ndarray  # (N, 8) float64
    action: np.ndarray  # (N, 8) float64

    @property
    def frames(self) -> int:
        return len(self.track)


def episode_actions(track: PoseTrack, speed: float = DEFAULT_SPEED) -> EpisodeActions:
    """States and relative actions of `track` played `speed` times faster."""
    fast = resample(track, speed)
    return EpisodeActions(fast, speed, fast.states(), relative_actions(fast))


def write_actions(folder: str | Path, speed: float = DEFAULT_SPEED) -> Path:
    """`actions.parquet` in an episode folder, from its `poses.json`; returns its path."""
    import pyarrow.parquet as pq

    folder = Path(folder)
    labels = episode_actions(load_track(folder), speed)
    with atomic_path(folder / "actions.parquet") as tmp:
        pq.write_table(actions_table(labels), tmp)
    return folder / "actions.parquet"


def actions_table(labels: EpisodeActions):
    """The pyarrow table of `actions.parquet` (module docstring)."""
    import pyarrow as pa

    track = labels.track
    meta = {"state_names": STATE_NAMES, "action_names": ACTION_NAMES, "quaternion_order": "xyzw",
            "frame": "T_camera_tool, OpenCV camera frame", "units": "m, rad, s", "speed_factor": labels.speed,
            "fps": track.fps}
    return pa.table({
        "frame_index": pa.array(np.arange(labels.frames), pa.int64()),
        "timestamp": pa.array(track.timestamp, pa.float64()),
        "source_index": pa.array(track.source_index, pa.int64()),
        "state": vectors(labels.state),
        "action": vectors(labels.action),
        "confidence": pa.array(track.confidence, pa.float32()),
    }).replace_schema_metadata({"surgvil_label": json.dumps(meta)})


def vectors(values: np.ndarray, dtype: str = "float32"):
    """(N, D) values as a pyarrow fixed-size list column (what `datasets.Sequence(length=D)` reads)."""
    import pyarrow as pa

    values = np.ascontiguousarray(values, dtype=dtype)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])
