"""The renderer against MuJoCo: silhouettes (label image) and depth, full frames and crops."""

from pathlib import Path

import cv2
import mujoco
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.instruments.model import _from_mujoco
from surgvil_label.render import crop_intrinsics, render
from surgvil_label.video import Camera

from render_helpers import random_configurations, torch_inputs

SIZE = 256
FULL = Camera.from_fov(SIZE, SIZE, 60.0)
CROP_BOX_PX, CROP_SIZE = 48, 192  # full-image pixels around the wrist, rendered at 4x
MIN_COVER = 0.01

# Every primitive kind, in the frames the loader expects (shaft, pitch link, tool, blades).
ALL_KINDS_XML = """
<mujoco model="allkinds">
  <compiler angle="degree" autolimits="true"/>
  <default><geom contype="0" conaffinity="0" group="1"/><joint limited="true"/><site group="4"/></default>
  <worldbody>
    <body name="shaft" pos="0 0 0.1">
      <freejoint name="base"/>
      <geom name="tube" type="capsule" size="0.004" fromto="0 0 -0.2 0 0 -0.008" rgba=".1 .1 .1 1"/>
      <geom name="ball" type="sphere" size="0.0035" pos="0 0 -0.004" rgba=".7 .7 .7 1"/>
      <body name="pitch_link">
        <joint name="pitch" type="hinge" axis="1 0 0" range="-80 80"/>
        <geom name="egg" type="ellipsoid" size="0.0025 0.0015 0.004" pos="0 0 0.004" euler="10 20 30" rgba=".7 .7 .7 1"/>
        <body name="tool" pos="0 0 0.0091">
          <joint name="yaw" type="hinge" axis="0 1 0" range="-80 80"/>
          <inertial pos="0 0 0" mass="0.001" diaginertia="1e-9 1e-9 1e-9"/>
          <site name="tip" pos="0 0 0.01"/>
          <geom name="pin" type="cylinder" size="0.001 0.003" euler="90 0 0" rgba=".7 .7 .7 1"/>
          <body name="blade1">
            <joint name="blade1" type="hinge" axis="0 1 0" range="0 40"/>
            <geom name="b1" type="box" size="0.0006 0.001 0.005" pos="0.0006 0 0.005" rgba=".8 .8 .8 1"/>
          </body>
          <body name="blade2">
            <joint name="blade2" type="hinge" axis="0 1 0" range="-40 0"/>
            <geom name="b2" type="capsule" size="0.0006 0.0045" pos="-0.0006 0 0.005" rgba=".8 .8 .8 1"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def all_kinds(tmp_path_factory):
    """An instrument made of every primitive kind, with a scene like the real ones."""
    folder = Path(tmp_path_factory.mktemp("allkinds"))
    (folder / "allkinds.xml").write_text(ALL_KINDS_XML)
    scene = load_instrument("lnd").scene_path.read_text().replace('file="lnd.xml"', 'file="allkinds.xml"')
    (folder / "scene.xml").write_text(scene)
    model = mujoco.MjModel.from_xml_path(str(folder / "allkinds.xml"))
    instrument = _from_mujoco("allkinds", folder, model)
    assert {g.kind for g in instrument.geoms} == {"sphere", "capsule", "ellipsoid", "cylinder", "box"}
    return instrument


def measure(instrument, reference, K: np.ndarray, T: np.ndarray, joints: np.ndarray):
    """(IoU, depth errors in metres on pixels both see) of one view, or None if the tool
    covers less than 1% of MuJoCo's image."""
    mask_mj, depth_mj = reference.render(T, joints)
    if mask_mj.mean() < MIN_COVER:
        return None
    height, width = mask_mj.shape
    out = render(instrument, *torch_inputs(T, joints, K), height, width)
    mask, depth = out.mask[0].numpy() > 0.5, out.depth[0].numpy()
    iou = (mask & mask_mj).sum() / (mask | mask_mj).sum()
    return iou, np.abs(depth - depth_mj)[_smooth_interior(mask & mask_mj, depth)]


def summarise(label: str, results) -> tuple[np.ndarray, np.ndarray]:
    results = [r for r in results if r is not None]
    ious, errors = np.array([r[0] for r in results]), np.concatenate([r[1] for r in results])
    print(f"\n{label}: {len(ious)} poses, IoU min {ious.min():.4f} mean {ious.mean():.4f}; depth |err| "
          f"median {1e3 * np.median(errors):.3f} mm, p99 {1e3 * np.percentile(errors, 99):.3f} mm, "
          f"max {1e3 * errors.max():.3f} mm, within 0.5 mm {np.mean(errors < 5e-4):.3%} of {errors.size} px")
    return ious, errors


def _smooth_interior(both: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Pixels both see, away from silhouettes and occlusion edges.

    MuJoCo draws cylinders and capsules as 28-sided prisms: where a ray grazes a
    silhouette, or crosses an occlusion edge, a sub-pixel shift of the edge changes the
    depth by millimetres, which says nothing about the depth of the surface.
    """
    interior = cv2.erode(both.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    padded = np.pad(depth, 1, mode="edge")
    jump = np.max([np.abs(padded[1 + dy : 1 + dy + depth.shape[0], 1 + dx : 1 + dx + depth.shape[1]] - depth)
                   for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1))], axis=0)
    return interior & (jump < 1e-3)


def assert_matches(ious: np.ndarray, errors: np.ndarray) -> None:
    assert len(ious) >= 4
    assert ious.min() >= 0.98
    assert np.median(errors) < 5e-5
    assert np.mean(errors < 5e-4) >= 0.995


def full_frame_results(instrument, seed, mujoco_reference):
    reference = mujoco_reference(instrument, FULL)
    return [measure(instrument, reference, FULL.K, T, joints) for T, joints in random_configurations(instrument, 6, seed)]


@pytest.mark.parametrize("name", ["lnd", "mcs"])
def test_full_frame_matches_mujoco(name, mujoco_reference):
    instrument = load_instrument(name)
    assert_matches(*summarise(f"{name} {SIZE}x{SIZE}", full_frame_results(instrument, 1, mujoco_reference)))


def test_every_primitive_kind_matches_mujoco(all_kinds, mujoco_reference):
    assert_matches(*summarise("all kinds", full_frame_results(all_kinds, 2, mujoco_reference)))


@pytest.mark.parametrize("name", ["lnd", "mcs"])
def test_wrist_crop_matches_mujoco(name, mujoco_reference):
    """A crop rendered through crop_intrinsics is MuJoCo's view through that crop's camera.

    The wrist stays within 3% of its depth of the optical axis, inside a fixed 48 px window
    at the image centre, so one MuJoCo camera serves every pose.
    """
    instrument = load_instrument(name)
    u, v, half = FULL.cx, FULL.cy, CROP_BOX_PX / 2
    K = crop_intrinsics(torch.as_tensor(FULL.K), torch.tensor([u - half, v - half, u + half, v + half]), CROP_SIZE, CROP_SIZE)[0].numpy()
    camera = Camera(CROP_SIZE, CROP_SIZE, K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    reference = mujoco_reference(instrument, camera)
    results = [measure(instrument, reference, K, T, joints) for T, joints in random_configurations(instrument, 6, 3, lateral=0.03)]
    assert_matches(*summarise(f"{name} wrist crop {CROP_SIZE}x{CROP_SIZE} (48 px window at 4x)", results))
