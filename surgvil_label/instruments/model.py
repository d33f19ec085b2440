"""The kinematic tree of an instrument, read from its MJCF.

Frames follow DESIGN.md: the shaft frame S is posed by `T_camera_shaft` (roll included),
pitch rotates about x_S, yaw about the pitch link's y, and the two blades about y_tool by
+jaw/2 and -jaw/2. Every stage describes a configuration by `T_camera_shaft` (4, 4) and
`joints = (pitch, yaw, jaw)` in radians.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

INSTRUMENTS_DIR = Path(__file__).resolve().parent
JOINT_NAMES = ("pitch", "yaw", "jaw")

# How each MJCF hinge follows the three joint values: angle = gain · (pitch, yaw, jaw).
# A new instrument uses these joint names; the blades split the jaw opening evenly.
HINGE_GAINS = {
    "pitch": (1.0, 0.0, 0.0),
    "yaw": (0.0, 1.0, 0.0),
    "blade1": (0.0, 0.0, 0.5),
    "blade2": (0.0, 0.0, -0.5),
}
ROOT_BODY = "shaft"
TOOL_BODY = "tool"
# Instruments whose jaws look the same turned half a turn about their bisector (the needle
# driver's straight, mirror-image jaws): no image tells such a pose from its half-turn twin.
HALF_TURN_SYMMETRIC = frozenset({"lnd"})
GEOM_KINDS = {2: "sphere", 3: "capsule", 4: "ellipsoid", 5: "cylinder", 6: "box"}


@dataclass(frozen=True, eq=False)
class Link:
    """One rigid body. `T_parent_link` is its pose in the parent at zero joint angle."""

    name: str
    parent: int  # index into Instrument.links; -1 for the shaft, posed by T_camera_shaft
    T_parent_link: np.ndarray  # (4, 4)
    hinge_axis: np.ndarray | None  # (3,) unit axis in the link frame, None when rigid
    hinge_point: np.ndarray  # (3,) a point on the axis, link frame, metres
    hinge_gain: np.ndarray  # (3,) hinge angle = hinge_gain · joints


@dataclass(frozen=True, eq=False)
class Geom:
    """A primitive geom. `size` has MuJoCo's meaning for its kind (half-sizes, metres)."""

    name: str
    kind: str  # sphere | capsule | ellipsoid | cylinder | box
    size: np.ndarray  # (3,)
    link: int
    T_link_geom: np.ndarray  # (4, 4)
    rgba: np.ndarray  # (4,)
    specular: float
    shininess: float


@dataclass(frozen=True, eq=False)
class Instrument:
    """An instrument's kinematic tree and geometry, ready for torch kinematics.

    Attributes:
        joint_limits: {"pitch"|"yaw"|"jaw": (low, high)} in radians; jaw is the full
            opening between the blades.
        tip_tool: (3,) the tip point in the tool frame, metres (from the MJCF site `tip`).
    """

    name: str
    folder: Path
    links: tuple[Link, ...]
    geoms: tuple[Geom, ...]
    joint_limits: dict[str, tuple[float, float]]
    tip_tool: np.ndarray
    tool_link: int
    _constants: dict = field(default_factory=dict, repr=False)

    @property
    def half_turn_symmetric(self) -> bool:
        return self.name in HALF_TURN_SYMMETRIC

    @property
    def xml_path(self) -> Path:
        return self.folder / f"{self.name}.xml"

    @property
    def scene_path(self) -> Path:
        return self.folder / "scene.xml"

    def forward_kinematics(self, T_camera_shaft, joints):
        """Every geom's pose in the camera frame: (B, 4, 4), (B, 3) -> (B, G, 4, 4)."""
        from surgvil_label.instruments.kinematics import geom_poses

        return geom_poses(self, T_camera_shaft, joints)

    def link_poses(self, T_camera_shaft, joints):
        """Every link's pose in the camera frame: (B, 4, 4), (B, 3) -> (B, L, 4, 4)."""
        from surgvil_label.instruments.kinematics import link_poses

        return link_poses(self, T_camera_shaft, joints)

    def posed(self, T_camera_shaft, joints):
        """(link poses (B, L, 4, 4), geom poses (B, G, 4, 4)) from one pass down the tree."""
        from surgvil_label.instruments.kinematics import geoms_of_links, link_poses

        links = link_poses(self, T_camera_shaft, joints)
        return links, geoms_of_links(self, links)

    def tool_pose(self, T_camera_shaft, joints):
        """T_camera_tool (B, 4, 4): origin on the yaw axis, z the jaw bisector."""
        return self.link_poses(T_camera_shaft, joints)[:, self.tool_link]

    def tip_camera(self, T_camera_shaft, joints):
        """The tip point in the camera frame (B, 3), metres."""
        T = self.tool_pose(T_camera_shaft, joints)
        tip = T.new_tensor(self.tip_tool)
        return T[:, :3, :3] @ tip + T[:, :3, 3]

    def clamp_joints(self, joints):
        """Joints (..., 3), a NumPy array or a torch tensor, clipped to the limits."""
        low, high = np.array([self.joint_limits[n] for n in JOINT_NAMES]).T
        if isinstance(joints, np.ndarray):
            return np.clip(joints, low, high)
        import torch

        return torch.clamp(joints, joints.new_tensor(low), joints.new_tensor(high))


def available_instruments() -> list[str]:
    """Names of the instrument folders that hold an MJCF of the same name."""
    return sorted(p.parent.name for p in INSTRUMENTS_DIR.glob("*/*.xml") if p.stem == p.parent.name)


@functools.cache
def load_instrument(name: str) -> Instrument:
    """Loads `instruments/<name>/<name>.xml` through MuJoCo into an Instrument."""
    if name not in available_instruments():
        raise ValueError(f"unknown instrument {name!r}; available: {', '.join(available_instruments())}")
    import mujoco

    folder = INSTRUMENTS_DIR / name
    model = mujoco.MjModel.from_xml_path(str(folder / f"{name}.xml"))
    return _from_mujoco(name, folder, model)


def _from_mujoco(name: str, folder: Path, model) -> Instrument:
    import mujoco

    body_ids = list(range(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, ROOT_BODY), model.nbody))
    index = {b: i for i, b in enumerate(body_ids)}
    links = tuple(_link(model, b, index) for b in body_ids)
    geoms = tuple(_geom(model, g, index) for g in range(model.ngeom) if model.geom_bodyid[g] in index)
    tool = index[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, TOOL_BODY)]
    tip = model.site_pos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tip")].copy()
    return Instrument(name, folder, links, geoms, _joint_limits(model), tip, tool)


def _link(model, body: int, index: dict[int, int]) -> Link:
    import mujoco

    parent = index.get(int(model.body_parentid[body]), -1)
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
    hinges = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body and model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    if len(hinges) > 1:
        raise ValueError(f"{name}: one hinge per body is supported, found {len(hinges)}")
    axis, point, gain = None, np.zeros(3), np.zeros(3)
    if hinges:
        joint = hinges[0]
        joint_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        if joint_name not in HINGE_GAINS:
            raise ValueError(f"hinge {joint_name!r}: expected one of {sorted(HINGE_GAINS)}")
        axis, point = model.jnt_axis[joint].copy(), model.jnt_pos[joint].copy()
        gain = np.array(HINGE_GAINS[joint_name])
    return Link(name, parent, _transform(model.body_pos[body], model.body_quat[body]), axis, point, gain)


def _geom(model, g: int, index: dict[int, int]) -> Geom:
    import mujoco

    kind = GEOM_KINDS.get(int(model.geom_type[g]))
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
    if kind is None:
        raise ValueError(f"geom {name!r}: only primitive geoms ({', '.join(GEOM_KINDS.values())}) are supported")
    material = model.geom_matid[g]
    rgba = model.mat_rgba[material] if material >= 0 else model.geom_rgba[g]
    specular = float(model.mat_specular[material]) if material >= 0 else 0.5
    shininess = float(model.mat_shininess[material]) if material >= 0 else 0.5
    return Geom(
        name,
        kind,
        model.geom_size[g].copy(),
        index[int(model.geom_bodyid[g])],
        _transform(model.geom_pos[g], model.geom_quat[g]),
        np.array(rgba, dtype=float),
        specular,
        shininess,
    )


def _joint_limits(model) -> dict[str, tuple[float, float]]:
    import mujoco

    def hinge_range(joint_name: str) -> np.ndarray:
        return model.jnt_range[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint_name)]

    blade = hinge_range("blade1")
    return {
        "pitch": tuple(float(v) for v in hinge_range("pitch")),
        "yaw": tuple(float(v) for v in hinge_range("yaw")),
        "jaw": (2.0 * float(blade[0]), 2.0 * float(blade[1])),
    }


def _transform(pos: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    import mujoco

    T = np.eye(4)
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat_wxyz, dtype=float))
    T[:3, :3] = mat.reshape(3, 3)
    T[:3, 3] = pos
    return T
