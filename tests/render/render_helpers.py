"""Helpers of the renderer tests: random in-view configurations and MuJoCo references."""

import mujoco
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from surgvil_label.instruments import JOINT_NAMES
from surgvil_label.instruments.mujoco_state import set_configuration
from surgvil_label.synth.scene import CAMERA, SceneRenderer, _set_camera, sample_instrument_look
from surgvil_label.video import Camera

SHAFT_LENGTH = 0.35


def random_configurations(instrument, n: int, seed: int, lateral: float = 0.25) -> list[tuple[np.ndarray, np.ndarray]]:
    """n configurations with the wrist 6-12 cm in front of the camera, at most
    `lateral` x depth off the optical axis, random orientation and joints within limits.

    The shaft runs 35 cm behind the wrist; orientations that bring it within 3 cm of the
    camera centre are redrawn (MuJoCo clips at its near plane, the renderer does not).
    """
    rng = np.random.default_rng(seed)
    low, high = np.array([instrument.joint_limits[k] for k in JOINT_NAMES]).T
    out = []
    while len(out) < n:
        z = rng.uniform(0.06, 0.12)
        wrist = np.array([*rng.uniform(-lateral * z, lateral * z, 2), z])
        R = Rotation.random(random_state=rng.integers(1 << 31)).as_matrix()
        if _segment_distance(wrist, wrist - SHAFT_LENGTH * R[:, 2]) < 0.03:
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, wrist
        out.append((T, rng.uniform(low, high)))
    return out


def _segment_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Distance from the origin to the segment a-b."""
    s = np.clip(-a @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0)
    return float(np.linalg.norm(a + s * (b - a)))


class MujocoReference:
    """MuJoCo's label image (via SceneRenderer) and z-depth for one camera."""

    def __init__(self, instrument, camera: Camera):
        self.scene = SceneRenderer(instrument, camera, sample_instrument_look(np.random.default_rng(0)))
        spec = mujoco.MjSpec.from_file(str(instrument.scene_path))
        _set_camera(spec, camera)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.depth_renderer = mujoco.Renderer(self.model, camera.height, camera.width)
        self.depth_renderer.enable_depth_rendering()

    def render(self, T: np.ndarray, joints: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, W) bool tool mask and (H, W) depth in metres (inf-like far value off the tool)."""
        _, labels = self.scene.render(T, joints)
        set_configuration(self.model, self.data, T, joints)
        mujoco.mj_forward(self.model, self.data)
        self.depth_renderer.update_scene(self.data, camera=CAMERA)
        return labels == 1, self.depth_renderer.render().copy()

    def close(self) -> None:
        self.scene.close()
        self.depth_renderer.close()


def torch_inputs(T: np.ndarray, joints: np.ndarray, K: np.ndarray, dtype=torch.float32):
    return (
        torch.as_tensor(T, dtype=dtype)[None],
        torch.as_tensor(joints, dtype=dtype)[None],
        torch.as_tensor(K, dtype=dtype),
    )
