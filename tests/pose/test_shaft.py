import json

import cv2
import numpy as np
import pytest

from surgvil_label.pose.frames import roll_of, shaft_frames
from surgvil_label.pose.shaft import ShaftAxis, shaft_axis_from_mask
from surgvil_label.video import Camera


def test_shaft_axis_from_masks_matches_ground_truth(synth_episode):
    angles, offsets, along = [], [], []
    for seed in (9, 10, 11):
        episode = synth_episode(frames=6, width=960, height=540, seed=seed, instrument=("lnd", "mcs")[seed % 2])
        gt = json.loads((episode / "gt.json").read_text())
        camera = Camera.load(episode / "camera.json")
        for frame in gt["frames"]:
            tool = cv2.imread(str(episode / "masks" / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1
            axis = shaft_axis_from_mask(tool, camera.K)
            assert axis is not None
            T = np.array(frame["T_camera_shaft"])
            angles.append(np.degrees(np.arccos(np.clip(axis.direction @ T[:3, 2], -1, 1))))
            d = axis.origin - T[:3, 3]
            along.append(abs(d @ T[:3, 2]))
            offsets.append(np.linalg.norm(d - (d @ T[:3, 2]) * T[:3, 2]))
    assert np.median(angles) < 3.0
    assert np.median(offsets) < 0.002
    assert np.median(along) < 0.003


def test_no_axis_without_a_shaft():
    K = Camera.from_fov(320, 180).K
    assert shaft_axis_from_mask(np.zeros((180, 320), bool), K) is None
    blob = np.zeros((180, 320), np.uint8)
    cv2.circle(blob, (160, 90), 30, 1, -1)
    assert shaft_axis_from_mask(blob.astype(bool), K) is None  # round, not elongated


def test_roll_round_trip():
    rng = np.random.default_rng(0)
    direction = rng.normal(size=(20, 3)) + [0, 0, 2]
    roll = rng.uniform(-np.pi, np.pi, 20)
    T = shaft_frames(rng.normal(size=(20, 3)), direction, roll)
    np.testing.assert_allclose(roll_of(T), roll, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(T[:, :3, :3]), 1.0, atol=1e-12)


def test_a_segmenters_ragged_edges_neither_flip_the_shaft_nor_end_it_early(synth_episode):
    """Bumps along the shaft's edge, as a segmenter leaves them, used to end the tube right
    after the first bump (a "narrowing" against the bump's width) and flip the axis."""
    episode = synth_episode(frames=6, width=960, height=540, seed=9, instrument="mcs")
    gt = json.loads((episode / "gt.json").read_text())
    camera = Camera.load(episode / "camera.json")
    rng = np.random.default_rng(3)
    for frame in gt["frames"]:
        tool = cv2.imread(str(episode / "masks" / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1
        ragged = tool.astype(np.uint8)
        contour = max(cv2.findContours(ragged, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)[0], key=len)[:, 0]
        for x, y in contour[rng.choice(len(contour), 12, replace=False)]:
            cv2.circle(ragged, (int(x), int(y)), 4, 1, -1)
        T = np.array(frame["T_camera_shaft"])
        axis = shaft_axis_from_mask(ragged.astype(bool), camera.K)
        assert axis is not None
        assert axis.direction @ T[:3, 2] > np.cos(np.radians(5))
        assert np.linalg.norm(axis.origin - T[:3, 3]) < 0.004


def test_a_tube_end_hidden_by_another_instrument_is_reported_as_a_bound(synth_episode, past_line_across_shaft):
    """Another instrument in front of the shaft's distal part: the tube seems to end where it
    disappears. The axis says its end was not seen, and its origin is short of the truth."""
    episode = synth_episode(frames=6, width=960, height=540, seed=9, instrument="mcs")
    gt = json.loads((episode / "gt.json").read_text())
    camera = Camera.load(episode / "camera.json")
    for frame in gt["frames"]:
        tool = cv2.imread(str(episode / "masks" / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1
        T = np.array(frame["T_camera_shaft"])
        # A band 40 px wide across the shaft, 30 mm proximal of the shaft origin, hides everything beyond it.
        past = past_line_across_shaft(T, camera.K, tool.shape)
        occluder = (past > 0) & (past < 40)
        cut = tool & (past < 0)
        seen = shaft_axis_from_mask(tool, camera.K, hidden=occluder & ~tool)
        hidden = shaft_axis_from_mask(cut, camera.K, hidden=occluder)
        assert seen is not None and seen.end_seen
        assert hidden is not None and not hidden.end_seen
        assert hidden.direction @ T[:3, 2] > np.cos(np.radians(3))
        along = (hidden.origin - T[:3, 3]) @ T[:3, 2]
        assert -0.045 < along < -0.015  # about 30 mm short: where the tube disappears
        assert shaft_axis_from_mask(cut, camera.K).end_seen  # without knowing of the occluder, it cannot tell


def test_a_tilted_axis_projects_onto_the_same_image_line():
    """Tilting turns the axis towards or away from the camera about its origin: the points
    along it still project onto the line the untilted axis projects onto."""
    K = Camera.from_fov(960, 540).K
    axis = ShaftAxis(origin=np.array([0.01, -0.005, 0.1]), direction=np.array([0.6, 0.2, 0.4]) / np.linalg.norm([0.6, 0.2, 0.4]),
                     edge_residual_px=0.0)
    tilted = axis.tilted(np.radians(15.0))
    assert np.degrees(np.arccos(tilted.direction @ axis.direction)) == pytest.approx(15.0)
    np.testing.assert_allclose(tilted.origin, axis.origin)

    def pixel(p):
        q = K @ p
        return q[:2] / q[2]

    a, b = pixel(axis.origin), pixel(axis.origin + 0.02 * axis.direction)
    normal = np.array([b[1] - a[1], a[0] - b[0]]) / np.linalg.norm(b - a)
    for s in (-0.03, 0.01, 0.04):
        assert abs((pixel(tilted.origin + s * tilted.direction) - a) @ normal) < 1e-6


def test_an_axis_takes_another_directions_tilt_on_its_own_image_line():
    K = Camera.from_fov(960, 540).K
    axis = ShaftAxis(origin=np.array([0.01, -0.005, 0.1]), direction=np.array([0.6, 0.2, 0.4]) / np.linalg.norm([0.6, 0.2, 0.4]),
                     edge_residual_px=0.0)
    tilted = axis.tilted(np.radians(12.0))
    # A direction off the axis's plane by a turn about the axis itself: only its tilt is kept.
    off_plane = tilted.direction + 0.1 * np.cross(axis.origin, axis.direction) / np.linalg.norm(np.cross(axis.origin, axis.direction))
    kept = axis.with_tilt_of(off_plane)
    np.testing.assert_allclose(kept.direction, tilted.direction, atol=1e-12)
    np.testing.assert_allclose(axis.with_tilt_of(axis.direction).direction, axis.direction, atol=1e-12)
    assert kept.origin is axis.origin and np.linalg.norm(kept.direction) == pytest.approx(1.0)
