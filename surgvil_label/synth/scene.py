"""MuJoCo rendering of an instrument (and optionally a needle) through an OpenCV camera.

The scene is the instrument's `scene.xml` with the endoscope camera set to the episode's
intrinsics: at the world origin with quat "0 1 0 0" MuJoCo's world frame is the OpenCV
camera frame, and `focalpixel`/`principalpixel` reproduce K exactly (DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgvil_label.instruments import Instrument
from surgvil_label.instruments.mujoco_state import set_configuration
from surgvil_label.synth.needle import NEEDLE_RADIUS, THREAD_RADIUS, Needle
from surgvil_label.video import Camera

CAMERA = "endoscope"
LIGHT = "endoscope_light"
NEEDLE_PREFIX = "needle_"
TOOL, NEEDLE_LABEL = 1, 2


@dataclass(frozen=True)
class InstrumentLook:
    """Per-episode appearance of the instrument: colours and gloss of its materials."""

    shaft_gray: float
    metal_gray: float
    metal_tint: tuple[float, float, float]
    specular: float
    shininess: float
    light_attenuation: tuple[float, float, float]


def sample_instrument_look(rng: np.random.Generator) -> InstrumentLook:
    tint = 1.0 + rng.uniform(-0.04, 0.04, 3)
    return InstrumentLook(
        shaft_gray=rng.uniform(0.04, 0.2),
        metal_gray=rng.uniform(0.55, 0.85),
        metal_tint=tuple(tint.tolist()),
        specular=rng.uniform(0.4, 1.0),
        shininess=rng.uniform(0.3, 0.95),
        light_attenuation=(rng.uniform(0.1, 0.4), rng.uniform(2.0, 6.0), rng.uniform(20.0, 60.0)),
    )


class SceneRenderer:
    """Renders RGB and a label image (0 background, 1 tool, 2 needle) per configuration."""

    def __init__(self, instrument: Instrument, camera: Camera, look: InstrumentLook, needle: Needle | None = None):
        import mujoco

        spec = mujoco.MjSpec.from_file(str(instrument.scene_path))
        _set_camera(spec, camera)
        _apply_look(spec, look)
        if needle is not None:
            _add_needle(spec, needle)
        self._model = spec.compile()
        self._data = mujoco.MjData(self._model)
        self._renderer = mujoco.Renderer(self._model, camera.height, camera.width)
        self._labels = self._geom_labels()
        self._camera = mujoco.mj_name2id(self._model, mujoco.mjtObj.mjOBJ_CAMERA, CAMERA)
        self._mujoco = mujoco

    def render(self, T_world_shaft: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3) on black, labels uint8 (H, W); T (4, 4), joints (3,) radians.

        The world frame is the camera frame until `rotate_camera` turns the camera.
        """
        rgb, geom_ids = self._render(T_world_shaft, joints)
        return rgb, self._labels[geom_ids + 1]  # id -1 is the background

    def render_with_depth(self, T_world_shaft: np.ndarray, joints: np.ndarray):
        """RGB, labels and depth float32 (H, W), metres along the view axis, inf off the scene.

        One more pass than `render`; episodes with several instruments composite their
        separately rendered instruments by it.
        """
        rgb, geom_ids = self._render(T_world_shaft, joints)
        self._renderer.enable_depth_rendering()
        try:
            depth = self._renderer.render().astype(np.float32)
        finally:
            self._renderer.disable_depth_rendering()
        depth[geom_ids < 0] = np.inf
        return rgb, self._labels[geom_ids + 1], depth

    def rotate_camera(self, R_camera_world: np.ndarray) -> None:
        """Turns the endoscope about its optical centre: (3, 3), world -> OpenCV camera."""
        # MuJoCo's camera looks along its -z with y up: OpenCV's axes turned 180 deg about x.
        R_world_mjcam = np.asarray(R_camera_world, float).T @ np.diag([1.0, -1.0, -1.0])
        quat = np.zeros(4)
        self._mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R_world_mjcam).ravel())
        self._model.cam_quat[self._camera] = quat

    def _render(self, T_world_shaft, joints) -> tuple[np.ndarray, np.ndarray]:
        set_configuration(self._model, self._data, T_world_shaft, joints)
        self._mujoco.mj_forward(self._model, self._data)
        self._renderer.update_scene(self._data, camera=CAMERA)
        rgb = self._renderer.render().copy()
        self._renderer.enable_segmentation_rendering()
        try:
            geom_ids = self._renderer.render()[..., 0]
        finally:
            self._renderer.disable_segmentation_rendering()
        return rgb, geom_ids

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _geom_labels(self) -> np.ndarray:
        """Lookup table from geom id + 1 to label."""
        names = [self._model.geom(g).name for g in range(self._model.ngeom)]
        labels = [NEEDLE_LABEL if n.startswith(NEEDLE_PREFIX) else TOOL for n in names]
        return np.array([0, *labels], dtype=np.uint8)


def _set_camera(spec, camera: Camera) -> None:
    cam = spec.camera(CAMERA)
    cam.resolution = [camera.width, camera.height]
    cam.sensor_size = [camera.width * 1e-5, camera.height * 1e-5]
    cam.focal_pixel = [camera.fx, camera.fy]
    # MuJoCo measures the principal point from the image centre, in pixel-centre units.
    cam.principal_pixel = [camera.width / 2 - camera.cx - 0.5, camera.height / 2 - camera.cy - 0.5]
    spec.visual.global_.offwidth = max(camera.width, spec.visual.global_.offwidth)
    spec.visual.global_.offheight = max(camera.height, spec.visual.global_.offheight)
    # No multisampling: RGB edges then match the label image; the camera blur softens them.
    spec.visual.quality.offsamples = 0


def _apply_look(spec, look: InstrumentLook) -> None:
    for material in spec.materials:
        if material.name.endswith("_shaft"):
            material.rgba = [look.shaft_gray, look.shaft_gray, look.shaft_gray * 1.05, 1.0]
        else:
            material.rgba = [*(look.metal_gray * np.array(look.metal_tint)).clip(0, 1), 1.0]
            material.specular, material.shininess = look.specular, look.shininess
    spec.light(LIGHT).attenuation = list(look.light_attenuation)


def _add_needle(spec, needle: Needle) -> None:
    import mujoco

    chains = [(needle.arc, NEEDLE_RADIUS, needle.needle_rgba), (needle.thread, THREAD_RADIUS, needle.thread_rgba)]
    k = 0
    for points, radius, rgba in chains:
        for a, b in zip(points[:-1], points[1:]):
            geom = spec.worldbody.add_geom()
            geom.name, geom.type = f"{NEEDLE_PREFIX}{k}", mujoco.mjtGeom.mjGEOM_CAPSULE
            geom.fromto, geom.size = [*a, *b], [radius, 0.0, 0.0]
            geom.rgba, geom.contype, geom.conaffinity = list(rgba), 0, 0
            k += 1
