"""What the tests expect of an exported episode, computed from its folder independently of the writers."""

import json

import numpy as np
from scipy.spatial.transform import Rotation


def source_states(folder):
    """(N, 8) [x, y, z, qx, qy, qz, qw, jaw] of every source frame, straight from poses.json."""
    frames = json.loads((folder / "poses.json").read_text())["frames"]
    T = np.array([f["T_camera_tool"] for f in frames])
    quat = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    jaw = np.array([f["joints"]["jaw"] for f in frames])
    return np.concatenate([T[:, :3, 3], quat, jaw[:, None]], axis=1), np.array([f["confidence"] for f in frames])


def on_grid(frames, speed=1.2):
    """(output frame, source frame) pairs where the resampled time lands exactly on a source frame."""
    pairs = []
    for k in range(int(np.floor((frames - 1) / speed + 1e-9)) + 1):
        s = k * speed
        if abs(s - round(s)) < 1e-9:
            pairs.append((k, round(s)))
    return pairs


def assert_same_pose(state, expected, atol=1e-5):
    """Equal poses: position and jaw equal, quaternions equal up to sign."""
    assert np.allclose(state[[0, 1, 2, 7]], expected[[0, 1, 2, 7]], atol=atol)
    assert abs(abs(np.dot(state[3:7], expected[3:7])) - 1.0) < 1e-5


def video_frames(path):
    import av

    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])]


def stretch_labels(folder, start, end, speed=1.2):
    """The labels frames [start, end) of an episode should export, from that slice of poses.json alone."""
    from surgvil_label.actions import episode_actions, track_from_poses

    document = json.loads((folder / "poses.json").read_text())
    frames = [{**f, "index": f["index"] - start} for f in document["frames"][start:end]]
    return episode_actions(track_from_poses({**document, "frames": frames}), speed)
