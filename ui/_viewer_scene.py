"""What the 3D review view draws for one episode, read from its folder; no viser state here.

Everything is in the endoscope's camera frame, OpenCV convention (+x right, +y down,
+z forward), in metres, the frame poses.json uses, so no pose is ever converted to
another world frame. Heavy modules (torch, trimesh, cv2) are imported inside the
functions: the API process imports `ui/` and must stay light.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

IMAGE_WIDTH = 320  # px: frames are downscaled to this width before they go to the browser
OK_RGB = (40, 170, 90)  # trajectory segments of clean frames
FLAGGED_RGB = (230, 80, 30)  # ... and of frames with any flag (low_confidence, occluded, ...)


@dataclass(frozen=True, eq=False)
class EpisodeScene:
    """One labelled episode, ready to draw.

    Attributes:
        index: (N,) frame index within the episode (0 = the episode's first frame).
        T_camera_geom: (N, G, 4, 4) every geom's pose per frame, camera frame, metres.
        tip_camera: (N, 3) the tool tip per frame, camera frame, metres.
        confidence: (N,) per-frame label confidence in [0, 1].
        flags: per frame, the fit's flags (e.g. ["low_confidence"]).
        camera: camera.json's intrinsics {width, height, fx, fy, cx, cy, dist}.
        needle: needle.json's "needle" (first-frame centre/tangent in px) or None.
    """

    episode_id: int
    video: Path
    start: int
    fps: float
    task: str
    instrument: str
    camera: dict
    index: np.ndarray
    T_camera_geom: np.ndarray
    tip_camera: np.ndarray
    confidence: np.ndarray
    flags: list[list[str]]
    needle: dict | None

    @property
    def frames(self) -> int:
        return len(self.index)

    def flagged(self, i: int) -> bool:
        return bool(self.flags[i])


def load_episode_scene(folder: Path, episode_id: int) -> EpisodeScene:
    """Reads an episode folder (DESIGN.md "Stage contracts") and poses every geom in every frame.

    Raises FileNotFoundError when the folder or one of its files is missing (poses.json
    appears only once the episode is labelled), with what to do about it.
    """
    folder = Path(folder)
    episode = _read_json(folder / "episode.json", f"episode {episode_id} has no folder {folder}")
    camera = _read_json(folder / "camera.json", f"episode {episode_id} has no camera.json")
    poses = _read_json(folder / "poses.json", f"episode {episode_id} has no poses.json yet: "
                                              "open it in the 3D view once it is labelled")
    frames = poses["frames"]
    if not frames:
        raise ValueError(f"episode {episode_id}: poses.json has no frames")
    needle_path = folder / "needle.json"
    needle = json.loads(needle_path.read_text()).get("needle") if needle_path.exists() else None
    return EpisodeScene(
        episode_id=episode_id,
        video=Path(episode["video"]),
        start=int(episode["start"]),
        fps=float(episode.get("fps") or poses.get("fps") or 30.0),
        task=episode["task"],
        instrument=episode["instrument"],
        camera=camera,
        index=np.array([f["index"] for f in frames], dtype=int),
        T_camera_geom=geom_poses_per_frame(episode["instrument"], frames),
        tip_camera=np.array([f["tip_camera"] for f in frames], dtype=float),
        confidence=np.array([f.get("confidence", 1.0) for f in frames], dtype=float),
        flags=[list(f.get("flags", [])) for f in frames],
        needle=needle,
    )


def _read_json(path: Path, missing: str) -> dict:
    if not path.exists():
        raise FileNotFoundError(missing)
    return json.loads(path.read_text())


def geom_poses_per_frame(instrument_name: str, frames: list[dict]) -> np.ndarray:
    """(N, G, 4, 4) geom poses in the camera frame, all frames in one batched kinematics call."""
    import torch

    from surgvil_label.instruments import JOINT_NAMES, load_instrument
    from surgvil_label.instruments.kinematics import geom_poses

    instrument = load_instrument(instrument_name)
    T_camera_shaft = torch.tensor([f["T_camera_shaft"] for f in frames], dtype=torch.float64)
    joints = torch.tensor([[f["joints"][n] for n in JOINT_NAMES] for f in frames], dtype=torch.float64)
    with torch.no_grad():
        return geom_poses(instrument, T_camera_shaft, joints).numpy()


def geom_meshes(instrument_name: str) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, vertices (V, 3) m, faces (F, 3), rgba (4,) in [0, 1]) per geom, in the geom's own frame.

    Sizes have MuJoCo's meaning (half-sizes); capsules and cylinders run along the geom's z,
    as trimesh builds them, centred on the origin.
    """
    from surgvil_label.instruments import load_instrument

    return [(g.name, *_primitive(g.kind, g.size), g.rgba) for g in load_instrument(instrument_name).geoms]


def _primitive(kind: str, size: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=size[0])
    elif kind == "ellipsoid":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
        mesh.apply_scale(size[:3])
    elif kind == "capsule":
        mesh = trimesh.creation.capsule(height=2.0 * size[1], radius=size[0], count=[16, 16])
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=size[0], height=2.0 * size[1], sections=24)
    elif kind == "box":
        mesh = trimesh.creation.box(extents=2.0 * np.asarray(size[:3]))
    else:
        raise ValueError(f"geom kind {kind!r} has no mesh; expected sphere, capsule, ellipsoid, cylinder or box")
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def wxyz_position(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 4, 4) poses -> (..., 4) unit quaternions wxyz and (..., 3) translations (viser's pose form)."""
    import viser.transforms as vtf

    return vtf.SO3.from_matrix(T[..., :3, :3]).wxyz, T[..., :3, 3]


def vertical_fov(camera: dict) -> float:
    """The endoscope's vertical field of view in radians, from fy and the image height."""
    return 2.0 * math.atan(camera["height"] / (2.0 * camera["fy"]))


def frustum_scale(camera: dict, image_depth: float) -> float:
    """The viser frustum `scale` that puts its image plane `image_depth` metres along +z.

    viser normalises the frustum to a fixed volume (client CameraFrustumVariants.tsx:
    depth = scale / cbrt(tan(fov/2)^2 * aspect / 3)); the image is drawn centred on the
    axis, so a principal point off centre shifts it slightly against the 3D model.
    """
    tan_half = math.tan(vertical_fov(camera) / 2.0)
    aspect = camera["width"] / camera["height"]
    return image_depth * (tan_half * tan_half * aspect / 3.0) ** (1.0 / 3.0)


def trajectory_segments(scene: EpisodeScene) -> tuple[np.ndarray, np.ndarray]:
    """The tip path as line segments (N-1, 2, 3) m and their colours (N-1, 2, 3) uint8.

    A segment takes the flagged colour when either of its frames is flagged, so a single
    bad frame still shows.
    """
    tips = scene.tip_camera
    if len(tips) < 2:  # one frame: a zero-length segment keeps the handle (and its tests) uniform
        tips = np.concatenate([tips, tips])
    points = np.stack([tips[:-1], tips[1:]], axis=1)
    bad = np.array([scene.flagged(min(i, scene.frames - 1)) for i in range(len(tips))])
    segment_bad = bad[:-1] | bad[1:]
    colors = np.where(segment_bad[:, None], FLAGGED_RGB, OK_RGB).astype(np.uint8)
    return points, np.repeat(colors[:, None, :], 2, axis=1)


def needle_ray(scene: EpisodeScene, depth: float) -> np.ndarray | None:
    """The viewing ray through needle.json's centre pixel, origin to `depth` m, as one segment (1, 2, 3).

    The needle is found in 2D only: it lies somewhere on this ray. None without a needle.
    """
    if not scene.needle:
        return None
    u, v = scene.needle["center_px"]
    c = scene.camera
    direction = np.array([(u - c["cx"]) / c["fx"], (v - c["cy"]) / c["fy"], 1.0])
    return np.array([[np.zeros(3), direction * depth]])


def frame_image(scene: EpisodeScene, i: int) -> np.ndarray:
    """Frame i of the episode, RGB uint8 (h, IMAGE_WIDTH, 3), downscaled for the browser."""
    import cv2

    from surgvil_label.video import read_frame

    rgb = read_frame(scene.video, scene.start + int(scene.index[i]))
    height = max(1, round(rgb.shape[0] * IMAGE_WIDTH / rgb.shape[1]))
    return cv2.resize(rgb, (IMAGE_WIDTH, height), interpolation=cv2.INTER_AREA)
