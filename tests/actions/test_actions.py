"""Poses -> states, relative actions, resampling, statistics and actions.parquet."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from surgvil_label.actions import (
    PoseTrack, compose_actions, episode_actions, load_track, relative_actions, resample, statistics, to_wxyz,
    write_actions,
)

floats = st.floats(-1.0, 1.0, allow_nan=False, width=64)


@st.composite
def tracks(draw, max_frames=40):
    """Random tool tracks: any rotations (not just small steps), positions within a metre, jaw 0..1.4 rad."""
    n = draw(st.integers(1, max_frames))
    position = draw(arrays(np.float64, (n, 3), elements=floats))
    q = draw(arrays(np.float64, (n, 4), elements=floats).filter(lambda a: (np.linalg.norm(a, axis=1) > 0.1).all()))
    jaw = draw(arrays(np.float64, (n,), elements=st.floats(0.0, 1.4)))
    confidence = draw(arrays(np.float64, (n,), elements=st.floats(0.0, 1.0)))
    quat = to_wxyz(Rotation.from_quat(q).as_quat())
    from surgvil_label.actions.track import continuous

    return PoseTrack(30.0, position, continuous(quat), jaw, confidence, np.arange(n))


def same_rotations(q1, q2, atol):
    return np.allclose(np.abs(np.sum(q1 * q2, axis=1)), 1.0, atol=atol)


@settings(max_examples=60, deadline=None)
@given(tracks())
def test_composing_the_relative_actions_from_the_first_pose_gives_back_the_poses(track):
    actions = relative_actions(track)
    position, quat = compose_actions(track.position[0], track.quat_wxyz[0], actions[:-1])
    assert np.allclose(position, track.position, atol=1e-12)
    assert same_rotations(quat, track.quat_wxyz, atol=1e-9)
    # Continuous signs both: equal, not just equivalent; except after a half-turn between
    # frames, where the two signs are equally near and rounding picks one.
    half_turns = np.abs(np.sum(track.quat_wxyz[1:] * track.quat_wxyz[:-1], axis=1)) < 1e-6
    if not half_turns.any():
        assert np.allclose(quat, track.quat_wxyz, atol=1e-9)
    assert np.array_equal(actions[:, 7], np.append(track.jaw[1:], track.jaw[-1]))


@settings(max_examples=60, deadline=None)
@given(tracks())
def test_resampling_by_one_is_the_identity(track):
    same = resample(track, 1.0)
    assert len(same) == len(track)
    assert np.allclose(same.states(), track.states(), atol=1e-12)
    assert np.array_equal(same.confidence, track.confidence)
    assert np.array_equal(same.source_index, track.source_index)


@settings(max_examples=40, deadline=None)
@given(tracks(), st.floats(0.5, 3.0))
def test_resampled_poses_pass_through_the_source_poses_they_land_on(track, speed):
    fast = resample(track, speed)
    assert len(fast) == int(np.floor((len(track) - 1) / speed + 1e-9)) + 1
    assert np.allclose(np.linalg.norm(fast.quat_wxyz, axis=1), 1.0)
    on_frame = [(k, round(k * speed)) for k in range(len(fast)) if abs(k * speed - round(k * speed)) < 1e-12]
    for k, i in on_frame:
        assert np.allclose(fast.position[k], track.position[i], atol=1e-12)
        assert same_rotations(fast.quat_wxyz[k:k + 1], track.quat_wxyz[i:i + 1], 1e-9)
    assert set(fast.source_index) <= set(track.source_index)


def test_resampling_interpolates_positions_linearly_and_rotations_along_the_shortest_arc():
    angles = np.radians([0.0, 40.0])
    quat = to_wxyz(Rotation.from_euler("z", angles[:, None]).as_quat())
    track = PoseTrack(10.0, np.array([[0.0, 0, 0.1], [0.01, 0, 0.1]]), quat, np.array([0.0, 0.4]),
                      np.array([1.0, 0.3]), np.arange(2))
    half = resample(track, 0.5)
    assert len(half) == 3
    assert np.allclose(half.position[1], [0.005, 0, 0.1])
    assert np.isclose(Rotation.from_quat(half.states()[1, 3:7]).magnitude(), np.radians(20.0))
    assert np.isclose(half.jaw[1], 0.2)
    assert list(half.confidence) == [1.0, 0.3, 0.3]  # an interpolated pose is as good as its weaker end


def test_statistics_clip_at_the_2nd_and_98th_percentiles_before_mean_and_std():
    values = np.zeros((100, 2))
    values[:, 0] = np.arange(100)
    values[0, 1] = 1e6  # one wild fit
    stats = statistics(values)
    assert stats["count"] == [100]
    assert stats["min"] == [0.0, 0.0] and stats["max"] == [99.0, 1e6]
    assert abs(stats["mean"][1]) < 1e-9 and stats["std"][1] < 1e-9  # the outlier is clipped away
    assert np.isclose(stats["mean"][0], np.clip(np.arange(100), 1.98, 97.02).mean())
    assert set(stats) == {"mean", "std", "min", "max", "q01", "q99", "clip_low", "clip_high", "count"}
    with pytest.raises(ValueError, match="shape"):
        statistics(np.zeros((0, 3)))


def gt_poses(synth_episode, **config):
    """A poses.json document from a synthetic episode's ground truth (exact poses)."""
    episode = synth_episode(**config)
    document = json.loads((episode / "gt.json").read_text())
    for f in document["frames"]:
        f["confidence"] = 1.0
    return episode, document


def test_actions_parquet_holds_state_action_timestamp_and_confidence(synth_episode, tmp_path):
    episode, document = gt_poses(synth_episode, frames=13, seed=5)
    document["frames"][3]["confidence"] = 0.25
    (tmp_path / "poses.json").write_text(json.dumps(document))
    path = write_actions(tmp_path, speed=1.2)
    table = pq.read_table(path)
    assert table.num_rows == 11  # floor(12 / 1.2) + 1
    meta = json.loads(table.schema.metadata[b"surgvil_label"])
    assert meta["quaternion_order"] == "xyzw" and meta["speed_factor"] == 1.2
    state = np.array(table["state"].to_pylist())
    T0 = np.array(document["frames"][0]["T_camera_tool"])
    assert np.allclose(state[0, :3], T0[:3, 3], atol=1e-6)
    assert np.allclose(Rotation.from_quat(state[0, 3:7]).as_matrix(), T0[:3, :3], atol=1e-5)
    assert np.allclose(table["timestamp"].to_numpy(), np.arange(11) / 30.0)
    confidence = table["confidence"].to_numpy()
    assert confidence[2] == pytest.approx(0.25) and confidence[3] == pytest.approx(0.25)  # s = 2.4, 3.6
    assert confidence[0] == 1.0 and confidence[5] == 1.0
    labels = episode_actions(load_track(tmp_path), 1.2)
    assert np.allclose(np.array(table["action"].to_pylist()), labels.action, atol=1e-6)


def test_a_folder_without_poses_says_to_label_it_first(tmp_path):
    with pytest.raises(ValueError, match=r"no poses.json; run `surgvil-label label`"):
        load_track(tmp_path)
