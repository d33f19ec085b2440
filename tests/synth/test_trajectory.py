import math

import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.synth.trajectory import sample_trajectory
from surgvil_label.video import Camera

CAMERA = Camera.from_fov(960, 540, 60.0)
FPS = 30.0


@pytest.fixture(scope="module", params=[("lnd", 0), ("lnd", 1), ("mcs", 2), ("mcs", 3)])
def trajectory(request):
    name, seed = request.param
    instrument = load_instrument(name)
    return instrument, sample_trajectory(instrument, CAMERA, 900, FPS, np.random.default_rng(seed))


def test_wrist_stays_5_to_15_cm_from_the_camera(trajectory):
    _, tr = trajectory
    wrist = tr.T_camera_shaft[:, :3, 3]
    distance = np.linalg.norm(wrist, axis=1)
    assert wrist[:, 2].min() >= 0.05 and distance.max() <= 0.16


def test_pitch_and_yaw_within_70_degrees_and_the_jaw_opens_and_closes(trajectory):
    instrument, tr = trajectory
    assert np.abs(tr.joints[:, :2]).max() <= math.radians(70) + 1e-9
    jaw_max = instrument.joint_limits["jaw"][1]
    assert tr.joints[:, 2].min() < 0.1 * jaw_max and tr.joints[:, 2].max() > 0.4 * jaw_max
    assert (tr.joints[:, 2] >= 0).all()


def test_speeds_are_surgeon_like(trajectory):
    _, tr = trajectory
    speed = np.linalg.norm(np.diff(tr.T_camera_shaft[:, :3, 3], axis=0), axis=1) * FPS
    moving = speed[speed > 0.002]
    assert 0.01 <= np.median(moving) <= 0.03
    assert speed.max() < 0.15


def test_motion_is_smooth(trajectory):
    _, tr = trajectory
    wrist = tr.T_camera_shaft[:, :3, 3]
    acceleration = np.linalg.norm(np.diff(wrist, 2, axis=0), axis=1) * FPS**2
    assert np.percentile(acceleration, 99) < 0.5  # m/s^2


def test_rotations_are_proper_and_the_shaft_points_away_from_the_port(trajectory):
    _, tr = trajectory
    R = tr.T_camera_shaft[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    to_wrist = tr.T_camera_shaft[:, :3, 3] - tr.port_camera
    cos = np.einsum("ni,ni->n", to_wrist / np.linalg.norm(to_wrist, axis=1, keepdims=True), R[:, :, 2])
    np.testing.assert_allclose(cos, 1.0, atol=1e-9)


def test_tip_in_view_and_port_outside(trajectory):
    instrument, tr = trajectory
    tips = instrument.tip_camera(torch.from_numpy(tr.T_camera_shaft), torch.from_numpy(tr.joints)).numpy()
    uv = CAMERA.project(tips)
    assert (uv[:, 0] > 0).all() and (uv[:, 0] < CAMERA.width).all()
    assert (uv[:, 1] > 0).all() and (uv[:, 1] < CAMERA.height).all()
    port = tr.port_camera
    assert port[2] <= 0 or not (0 <= CAMERA.project(port[None])[0, 0] < CAMERA.width)


def test_same_seed_same_trajectory():
    instrument = load_instrument("lnd")
    a = sample_trajectory(instrument, CAMERA, 60, FPS, np.random.default_rng(4))
    b = sample_trajectory(instrument, CAMERA, 60, FPS, np.random.default_rng(4))
    np.testing.assert_array_equal(a.T_camera_shaft, b.T_camera_shaft)
    np.testing.assert_array_equal(a.joints, b.joints)
