"""Setting an instrument's configuration on a MuJoCo model that contains it."""

from __future__ import annotations

import numpy as np

from surgvil_label.instruments.model import HINGE_GAINS


def set_configuration(model, data, T_camera_shaft: np.ndarray, joints: np.ndarray) -> None:
    """Writes `T_camera_shaft` (4, 4) and joints (pitch, yaw, jaw) into `data.qpos`.

    The model's world frame must be the camera frame (scene.xml's camera convention).
    Call `mujoco.mj_forward` afterwards.
    """
    import mujoco

    base = model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, "base")]
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T_camera_shaft[:3, :3], dtype=float).ravel())
    data.qpos[base : base + 3] = T_camera_shaft[:3, 3]
    data.qpos[base + 3 : base + 7] = quat
    for name, gain in HINGE_GAINS.items():
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        if joint >= 0:
            data.qpos[model.jnt_qposadr[joint]] = float(np.dot(gain, joints))
