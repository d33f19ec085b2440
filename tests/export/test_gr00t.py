"""The `gr00t` export, read the way GR00T-H's loader reads it (DESIGN.md "Export"), plus the
checks that loader skips: lengths against the parquet and the video, dtypes, quaternion norms."""

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from export_checks import assert_same_pose, on_grid, source_states, video_frames
from surgvil_label.export import export_dataset

VIDEO = "observation.images.endoscope"
STATS_KEYS = {"mean", "std", "min", "max", "q01", "q99"}


@pytest.fixture(scope="module")
def dataset(labeled_episode, gt_episode, tmp_path_factory):
    root = tmp_path_factory.mktemp("gr00t") / "dataset"
    export_dataset([labeled_episode, gt_episode], root, "gr00t")
    return root


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def load_episode(root, info, index):
    """What LeRobotEpisodeLoader opens for one episode: its parquet (by data_path) and its video."""
    chunk = index // info["chunks_size"]
    data = pq.read_table(root / info["data_path"].format(episode_chunk=chunk, episode_index=index))
    videos = {key: root / info["video_path"].format(episode_chunk=chunk, episode_index=index, video_key=key)
              for key, ft in info["features"].items() if ft["dtype"] == "video"}
    return data, videos


def test_the_files_and_keys_gr00t_needs_are_there(dataset):
    info = json.loads((dataset / "meta/info.json").read_text())
    assert info["codebase_version"] == "v2.1" and info["robot_type"] == "dvrk"
    assert {"data_path", "chunks_size", "video_path"} <= set(info) and info["features"][VIDEO]["dtype"] == "video"
    episodes = read_jsonl(dataset / "meta/episodes.jsonl")
    assert [(e["episode_index"], e["length"]) for e in episodes] == [(0, 10), (1, 11)]
    assert read_jsonl(dataset / "meta/tasks.jsonl") == [{"task_index": 0, "task": "pick up the needle"},
                                                        {"task_index": 1, "task": "hand over the needle"}]
    modality = json.loads((dataset / "meta/modality.json").read_text())
    for part in ("state", "action"):
        slices = {k: (v["start"], v["end"]) for k, v in modality[part].items()}
        assert slices == {"psm1_pose": (0, 7), "psm1_gripper": (7, 8)}
    assert modality["video"] == {"endoscope": {"original_key": VIDEO}}
    assert modality["annotation"]["human.task_description"] == {"original_key": "task_index"}
    stats = json.loads((dataset / "meta/stats.json").read_text())
    data, _ = load_episode(dataset, info, 0)
    floats = [f.name for f in data.schema if "float" in str(f.type)]
    assert {"observation.state", "action", "observation.meta.label_confidence", "timestamp"} <= set(floats)
    for column in floats:  # a missing key is a hard error in GR00T's loader
        assert STATS_KEYS <= set(stats[column]), column
    assert len(stats["observation.state"]["q01"]) == 8
    assert info["surgvil_label"]["quaternion_order"] == "xyzw" and info["surgvil_label"]["missing_views"] == ["wrist"]


def test_gr00t_lengths_dtypes_and_quaternions_are_what_the_loader_assumes(dataset):
    info = json.loads((dataset / "meta/info.json").read_text())
    for episode in read_jsonl(dataset / "meta/episodes.jsonl"):
        data, videos = load_episode(dataset, info, episode["episode_index"])
        assert data.num_rows == episode["length"] == len(video_frames(videos[VIDEO]))  # GR00T would truncate
        for column in ("observation.state", "action"):
            assert str(data.schema.field(column).type) == "fixed_size_list<element: float>[8]"
            values = np.array(data[column].to_pylist())
            assert np.allclose(np.linalg.norm(values[:, 3:7], axis=1), 1.0, atol=1e-6)
        assert data["annotation.human.task_description"].to_pylist() == [episode["episode_index"]] * data.num_rows
        assert np.allclose(data["timestamp"].to_numpy(), np.arange(data.num_rows) / info["fps"], atol=1e-6)


def test_gr00t_state_and_action_are_absolute_poses(dataset, labeled_episode, gt_episode):
    info = json.loads((dataset / "meta/info.json").read_text())
    for index, folder in enumerate((labeled_episode, gt_episode)):
        data, _ = load_episode(dataset, info, index)
        state, action = (np.array(data[c].to_pylist()) for c in ("observation.state", "action"))
        expected, _ = source_states(folder)
        for k, i in on_grid(len(expected)):
            assert_same_pose(state[k], expected[i])
        assert np.array_equal(action[:-1], state[1:]) and np.array_equal(action[-1], state[-1])
