import mujoco
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from surgvil_label.instruments import available_instruments, load_instrument
from surgvil_label.instruments.mujoco_state import set_configuration

NAMES = available_instruments()
PITCH_TO_YAW = 0.0091
DESIGN_TIPS = {"lnd": (0.0, 0.0, 0.0102), "mcs": (0.0, -0.0016, 0.0155)}


def random_configurations(instrument, n, seed=0):
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    T[:, :3, 3] = rng.uniform([-0.05, -0.05, 0.04], [0.05, 0.05, 0.16], (n, 3))
    low, high = np.array([instrument.joint_limits[k] for k in ("pitch", "yaw", "jaw")]).T
    return T, rng.uniform(low, high, (n, 3))


def mujoco_forward(instrument, T, joints):
    model = mujoco.MjModel.from_xml_path(str(instrument.xml_path))
    data = mujoco.MjData(model)
    set_configuration(model, data, T, joints)
    mujoco.mj_forward(model, data)
    return model, data


def site(model, data, name):
    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name)
    return data.site_xpos[i].copy(), data.site_xmat[i].reshape(3, 3).copy()


def rx(a):
    return Rotation.from_euler("x", a).as_matrix()


def ry(a):
    return Rotation.from_euler("y", a).as_matrix()


def test_both_instruments_are_available():
    assert {"lnd", "mcs"} <= set(NAMES)


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("file", ["instrument", "scene"])
def test_model_loads_without_mujoco_warnings(name, file):
    warnings = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)
    try:
        instrument = load_instrument(name)
        path = instrument.xml_path if file == "instrument" else instrument.scene_path
        model = mujoco.MjModel.from_xml_path(str(path))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
    finally:
        mujoco.set_mju_user_warning(previous)
    assert warnings == []
    assert all(w.number == 0 for w in data.warning)


@pytest.mark.parametrize("name", NAMES)
def test_torch_kinematics_equals_mujoco(name):
    instrument = load_instrument(name)
    T, joints = random_configurations(instrument, 20)
    links = instrument.link_poses(torch.from_numpy(T), torch.from_numpy(joints)).numpy()
    geoms = instrument.forward_kinematics(torch.from_numpy(T), torch.from_numpy(joints)).numpy()
    for b in range(len(T)):
        model, data = mujoco_forward(instrument, T[b], joints[b])
        for i, link in enumerate(instrument.links):
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, link.name)
            np.testing.assert_allclose(links[b, i, :3, 3], data.xpos[body], atol=1e-6)
            np.testing.assert_allclose(links[b, i, :3, :3], data.xmat[body].reshape(3, 3), atol=1e-6)
        for g, geom in enumerate(instrument.geoms):
            gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom.name)
            np.testing.assert_allclose(geoms[b, g, :3, 3], data.geom_xpos[gid], atol=1e-6)
            np.testing.assert_allclose(geoms[b, g, :3, :3], data.geom_xmat[gid].reshape(3, 3), atol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_tool_frame_follows_design(name):
    """R_camera_tool = R_camera_shaft Rx(pitch) Ry(yaw); origin 9.1 mm along the pitch link."""
    instrument = load_instrument(name)
    T, joints = random_configurations(instrument, 10, seed=1)
    tool = instrument.tool_pose(torch.from_numpy(T), torch.from_numpy(joints)).numpy()
    tips = instrument.tip_camera(torch.from_numpy(T), torch.from_numpy(joints)).numpy()
    np.testing.assert_allclose(instrument.tip_tool, DESIGN_TIPS[name], atol=1e-12)
    for b, (pitch, yaw, _) in enumerate(joints):
        R_pitch = T[b, :3, :3] @ rx(pitch)
        origin = T[b, :3, 3] + R_pitch @ [0.0, 0.0, PITCH_TO_YAW]
        np.testing.assert_allclose(tool[b, :3, :3], R_pitch @ ry(yaw), atol=1e-9)
        np.testing.assert_allclose(tool[b, :3, 3], origin, atol=1e-9)
        model, data = mujoco_forward(instrument, T[b], joints[b])
        site_pos, site_mat = site(model, data, "tool")
        np.testing.assert_allclose(tool[b, :3, 3], site_pos, atol=1e-6)
        np.testing.assert_allclose(tool[b, :3, :3], site_mat, atol=1e-6)
        np.testing.assert_allclose(tips[b], site(model, data, "tip")[0], atol=1e-6)


@pytest.mark.parametrize("name", NAMES)
def test_yaw_axis_passes_through_tool_origin_and_blades_split_the_jaw(name):
    instrument = load_instrument(name)
    T = torch.eye(4, dtype=torch.float64)[None].repeat(2, 1, 1)
    joints = torch.tensor([[0.4, -0.6, 0.8], [0.4, 0.7, 0.8]], dtype=torch.float64)
    links = instrument.link_poses(T, joints)
    tool = links[:, instrument.tool_link]
    # Yaw turns about the tool origin: changing it leaves the origin where it was.
    torch.testing.assert_close(tool[0, :3, 3], tool[1, :3, 3])
    # The blades sit at +-jaw/2 about y_tool: their z axes open by jaw in the tool x-z plane.
    names = [link.name for link in instrument.links]
    z1 = (tool[0, :3, :3].T @ links[0, names.index("blade1"), :3, 2]).numpy()
    z2 = (tool[0, :3, :3].T @ links[0, names.index("blade2"), :3, 2]).numpy()
    np.testing.assert_allclose(z1, [np.sin(0.4), 0.0, np.cos(0.4)], atol=1e-12)
    np.testing.assert_allclose(z2, [-np.sin(0.4), 0.0, np.cos(0.4)], atol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_kinematics_is_differentiable(name):
    instrument = load_instrument(name)
    T, joints = random_configurations(instrument, 3, seed=2)
    T = torch.from_numpy(T).requires_grad_()
    joints = torch.from_numpy(joints).requires_grad_()
    instrument.forward_kinematics(T, joints)[..., :3, 3].sum().backward()
    assert torch.isfinite(joints.grad).all() and joints.grad[:, :2].abs().sum() > 0
    assert torch.isfinite(T.grad).all()
    assert torch.autograd.gradcheck(
        lambda j: instrument.tip_camera(T.detach(), j), (joints.detach().clone().requires_grad_(),)
    )


def test_float32_follows_input_dtype():
    instrument = load_instrument("lnd")
    T, joints = random_configurations(instrument, 4, seed=3)
    out = instrument.forward_kinematics(torch.from_numpy(T).float(), torch.from_numpy(joints).float())
    ref = instrument.forward_kinematics(torch.from_numpy(T), torch.from_numpy(joints))
    assert out.dtype == torch.float32 and out.shape == (4, len(instrument.geoms), 4, 4)
    np.testing.assert_allclose(out.numpy(), ref.numpy(), atol=1e-6)


@pytest.mark.gpu
def test_cuda_matches_cpu():
    instrument = load_instrument("mcs")
    T, joints = random_configurations(instrument, 8, seed=4)
    cpu = instrument.forward_kinematics(torch.from_numpy(T), torch.from_numpy(joints))
    gpu = instrument.forward_kinematics(torch.from_numpy(T).cuda(), torch.from_numpy(joints).cuda())
    assert gpu.device.type == "cuda"
    np.testing.assert_allclose(gpu.cpu().numpy(), cpu.numpy(), atol=1e-9)


def test_bad_inputs_have_clear_errors():
    instrument = load_instrument("lnd")
    with pytest.raises(ValueError, match=r"T_camera_shaft must be \(B, 4, 4\)"):
        instrument.forward_kinematics(torch.eye(4), torch.zeros(1, 3))
    with pytest.raises(ValueError, match="joints must be"):
        instrument.forward_kinematics(torch.eye(4)[None], torch.zeros(1, 2))
    with pytest.raises(ValueError, match="available: lnd, mcs"):
        load_instrument("hook")
