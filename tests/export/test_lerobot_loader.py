"""The `lerobot` export, read by the stock lerobot 0.4.4 `LeRobotDataset` in its own venv.

scripts/lerobot-env.sh builds that venv once (build/lerobot-venv, ~1.4 GB, ~1.5 min) and
returns at once afterwards; the loader runs as a subprocess, offline, with a fresh HF_HOME.
Beyond what the loader checks, the test checks what it lets through: episode lengths
against the parquet and the video, dtypes, quaternion norms, and values against poses.json.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from surgvil_label.actions import episode_actions, load_track
from surgvil_label.export import export_dataset
from export_checks import assert_same_pose, on_grid, source_states, stretch_labels, video_frames

ROOT = Path(__file__).resolve().parents[2]
VIDEO = "observation.images.endoscope"


@pytest.fixture(scope="module")
def lerobot_python():
    result = subprocess.run(["bash", str(ROOT / "scripts/lerobot-env.sh")], capture_output=True, text=True,
                            timeout=1800)
    if result.returncode != 0:
        pytest.skip("LOUD: the stock lerobot could not be installed by scripts/lerobot-env.sh, so the export was "
                    f"NOT checked with lerobot's loader:\n{result.stderr[-3000:]}")
    return result.stdout.strip().splitlines()[-1]


def read_with_lerobot(lerobot_python, root):
    """What lerobot returned for the dataset at `root`: ({key: array}, its summary)."""
    out = root.parent / "read.npz"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(root.parent / "hf"), "OMP_NUM_THREADS": "1"}
    result = subprocess.run([lerobot_python, str(Path(__file__).with_name("read_with_lerobot.py")), str(root),
                             str(out)], capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stderr[-4000:]
    print(result.stdout, file=sys.stderr)
    read = dict(np.load(out))
    return read, json.loads(str(read.pop("summary")))


@pytest.fixture(scope="module")
def read_back(lerobot_python, labeled_episode, gt_episode, tmp_path_factory):
    """(dataset folder, what lerobot returned: {key: array}, its summary)."""
    root = tmp_path_factory.mktemp("lerobot") / "dataset"
    export_dataset([labeled_episode, gt_episode], root, "lerobot")
    return root, *read_with_lerobot(lerobot_python, root)


def test_lerobot_reads_the_episodes_frames_fps_and_tasks(read_back, labeled_episode, gt_episode):
    root, read, summary = read_back
    lengths = [episode_actions(load_track(e), 1.2).frames for e in (labeled_episode, gt_episode)]
    assert lengths == [10, 11]  # floor((12 - 1) / 1.2) + 1, floor((13 - 1) / 1.2) + 1
    assert summary["num_episodes"] == 2 and summary["len"] == sum(lengths) == summary["num_frames"]
    assert summary["fps"] == 30 and summary["robot_type"] == "dvrk" and summary["camera_keys"] == [VIDEO]
    assert summary["video_backend"] == "torchcodec"
    assert summary["tasks"] == ["pick up the needle"] * 10 + ["hand over the needle"] * 11
    assert read["observation.state"].shape == (21, 8) and read["action"].shape == (21, 8)
    assert read[VIDEO].shape == (21, 3, 270, 480)
    assert read["observation.needle_pose"].shape == (21, 5)
    assert np.array_equal(read["episode_index"], [0] * 10 + [1] * 11)
    assert np.allclose(read["timestamp"], np.concatenate([np.arange(10), np.arange(11)]) / 30.0, atol=1e-6)
    for key in ("observation.state", "action", "observation.meta.label_confidence", "timestamp"):
        assert summary["dtypes"][key] == "torch.float32", key
    for key in ("observation.state", "action"):
        assert {"mean", "std", "min", "max", "q01", "q99", "count"} <= set(summary["stats_keys"][key])
    meta = summary["info"]["surgvil_label"]
    assert meta["quaternion_order"] == "xyzw" and meta["missing_views"] == ["wrist"]


def test_lerobot_values_match_the_poses(read_back, labeled_episode, gt_episode):
    _, read, _ = read_back
    state, action = read["observation.state"], read["action"]
    assert np.allclose(np.linalg.norm(state[:, 3:7], axis=1), 1.0, atol=1e-6)
    assert np.allclose(np.linalg.norm(action[:, 3:7], axis=1), 1.0, atol=1e-6)
    offset = 0
    for folder in (labeled_episode, gt_episode):
        expected, confidence = source_states(folder)
        labels = episode_actions(load_track(folder), 1.2)
        rows = slice(offset, offset + labels.frames)
        for k, i in on_grid(len(expected)):  # output frames that land on a source frame: its pose exactly
            assert_same_pose(state[offset + k], expected[i])
            assert np.isclose(read["observation.meta.label_confidence"][offset + k], confidence[i])
        assert np.allclose(state[rows], labels.state, atol=1e-6)
        assert np.allclose(action[rows], labels.action, atol=1e-6)
        # The relative action carries each frame to the next: the next position, the next jaw.
        assert np.allclose(state[rows][:-1, :3] + action[rows][:-1, :3], state[rows][1:, :3], atol=1e-6)
        assert np.allclose(action[rows][:-1, 7], state[rows][1:, 7], atol=1e-6)
        offset += labels.frames
    needle = json.loads((labeled_episode / "needle.json").read_text())["needle"]
    assert np.allclose(read["observation.needle_pose"][0], [*needle["center_px"], *needle["tangent_px"], 1.0])
    assert np.all(read["observation.needle_pose"][10:] == 0)  # the second episode has no needle


def test_lerobot_lengths_agree_across_metadata_parquet_and_video(read_back, labeled_episode):
    root, read, _ = read_back
    episodes = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    data = pq.read_table(root / "data/chunk-000/file-000.parquet")
    frames = video_frames(root / f"videos/{VIDEO}/chunk-000/file-000.mp4")
    assert [e["length"] for e in episodes] == [10, 11]
    assert data.num_rows == len(frames) == 21 == sum(e["length"] for e in episodes)
    assert [e["dataset_to_index"] - e["dataset_from_index"] for e in episodes] == [10, 11]
    assert data.schema.field("observation.state").type.value_type.bit_width == 32
    # The frames the loader decoded are the ones encoded, and show the episode's source frames.
    decoded = read[VIDEO].transpose(0, 2, 3, 1).astype(int)
    assert np.abs(decoded - np.stack(frames).astype(int)).mean() < 2.0
    source = video_frames(json.loads((labeled_episode / "episode.json").read_text())["video"])
    picks = episode_actions(load_track(labeled_episode), 1.2).track.source_index
    assert np.abs(decoded[:10] - np.stack([source[i] for i in picks]).astype(int)).mean() < 4.0


def test_lerobot_reads_a_split_export_one_episode_per_still_stretch(lerobot_python, moving_episode, tmp_path):
    """moving_episode turns before frames 12-21 and cuts at 28: two still stretches, 0-12 and 28-40."""
    root = tmp_path / "dataset"
    manifest = export_dataset([moving_episode], root, "lerobot")
    read, summary = read_with_lerobot(lerobot_python, root)
    assert [(e["start"], e["end"]) for e in manifest["episodes"]] == [(0, 12), (28, 40)]
    assert summary["num_episodes"] == 2 and summary["len"] == summary["num_frames"] == 20
    assert np.array_equal(read["episode_index"], [0] * 10 + [1] * 10)
    assert np.allclose(read["timestamp"], np.concatenate([np.arange(10), np.arange(10)]) / 30.0, atol=1e-6)
    assert read[VIDEO].shape == (20, 3, 270, 480)
    for i, e in enumerate(manifest["episodes"]):
        labels = stretch_labels(moving_episode, e["start"], e["end"])
        rows = read["episode_index"] == i
        assert np.allclose(read["observation.state"][rows], labels.state, atol=1e-6)
        assert np.allclose(read["action"][rows], labels.action, atol=1e-6)
    source = video_frames(json.loads((moving_episode / "episode.json").read_text())["video"])
    picks = [e["start"] + i for e in manifest["episodes"]
             for i in stretch_labels(moving_episode, e["start"], e["end"]).track.source_index]
    decoded = read[VIDEO].transpose(0, 2, 3, 1).astype(int)
    assert np.abs(decoded - np.stack([source[i] for i in picks]).astype(int)).mean() < 4.0
