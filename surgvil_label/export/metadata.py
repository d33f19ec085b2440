"""What an export says about itself: conventions a trainer needs, tasks, parquet tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import surgvil_label
from surgvil_label.actions import ACTION_NAMES, STATE_NAMES
from surgvil_label.export.sources import NEEDLE_NAMES, SourceEpisode


def conventions(sources: list[SourceEpisode], speed: float, absolute_action: bool) -> dict:
    """The `surgvil_label` block of `info.json`: frames, units, quaternion order, missing views."""
    return {
        "generator": f"surgvil-label {surgvil_label.__version__}",
        "labels": "weak: fitted to video by render-and-compare, not recorded from a robot",
        "state": {"names": list(STATE_NAMES), "pose": "T_camera_tool: the tool frame in the endoscope (OpenCV) "
                  "camera frame, x right, y down, z forward; the tool frame sits on the yaw axis, z_tool the "
                  "jaw bisector, y_tool the yaw axis", "units": "m, rad (jaw: full opening)"},
        "action": ({"names": list(STATE_NAMES), "definition": "absolute: the next frame's state (last frame: its own)"}
                   if absolute_action else
                   {"names": list(ACTION_NAMES), "definition": "relative, to the next frame: dp = p[t+1] - p[t] in "
                    "the camera frame; dq = q[t]^-1 q[t+1] (in the current tool frame); jaw = jaw[t+1] absolute; "
                    "last frame: no motion"}),
        "quaternion_order": "xyzw",
        "needle_pose": {"names": list(NEEDLE_NAMES), "definition": "first-frame needle arc midpoint (px) and unit "
                        "tangent towards the swaged end, repeated on every frame; seen = 0: no needle (zeros)"},
        "label_confidence": "per frame in [0, 1] from the fit's mask agreement; 0 where the tool is absent",
        "speed_factor": speed,
        "cameras": {"endoscope": "observation.images.endoscope (left endoscope view, not undistorted)",
                    "wrist": None},
        "missing_views": ["wrist"],  # no wrist camera in surgical video: the trainer uses its missing-view token
        "camera_intrinsics": sources[0].camera,
        "instruments": sorted({s.instrument for s in sources}),
    }


def task_indices(sources: list[SourceEpisode]) -> dict[str, int]:
    """Task string -> index, in order of first appearance."""
    tasks: dict[str, int] = {}
    for s in sources:
        tasks.setdefault(s.task, len(tasks))
    return tasks


def frames_table(columns: dict[str, np.ndarray]):
    """A pyarrow table of data columns: (N,) as scalars, (N, D) as fixed-size lists."""
    import pyarrow as pa

    from surgvil_label.actions.table import vectors

    return pa.table({k: (vectors(v, v.dtype) if v.ndim == 2 else pa.array(v)) for k, v in columns.items()})


def write_parquet(table, path: Path) -> None:
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def fps_value(fps: float) -> int | float:
    """LeRobot keeps fps as an int; keep a fractional rate (29.97) as it is."""
    return int(round(fps)) if abs(fps - round(fps)) < 1e-9 else fps
