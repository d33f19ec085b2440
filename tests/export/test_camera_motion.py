"""`--camera-motion split|drop|keep`: no exported action spans an endoscope turn or a cut.

moving_episode (conftest.MOVING) turns before frames 12-21 and cuts at 28: split exports
0-12 and 28-40 (21-28 is shorter than 10 frames); drop leaves it out; keep exports it whole.
"""

import json
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from export_checks import stretch_labels, video_frames
from surgvil_label.cli import main
from surgvil_label.export import ExportConfig, export_dataset
from surgvil_label.export.stretches import still_stretches

VIDEO = "observation.images.endoscope"
DATA = "data/chunk-000/file-000.parquet"
FLAGS = [*range(12, 22), 28]  # moving_episode's moved frames and its cut


@pytest.fixture(scope="module")
def split(moving_episode, gt_episode, tmp_path_factory):
    """The default (split) lerobot export of the moving episode and a still one: (root, manifest)."""
    root = tmp_path_factory.mktemp("split") / "dataset"
    return root, export_dataset([moving_episode, gt_episode], root, "lerobot")


def columns(root, *names):
    data = pq.read_table(root / DATA)
    return [np.array(data[n].to_pylist()) for n in names]


def test_split_exports_each_still_stretch_and_names_its_source_range(split, moving_episode, gt_episode):
    _, manifest = split
    motion = json.loads((moving_episode / "camera_motion.json").read_text())
    assert motion["moved_frames"] + motion["cuts"] == FLAGS  # gt.json's flags, as the docstring says
    assert manifest["config"] == {"speed": 1.2, "crf": 20, "camera_motion": "split", "min_frames": 10}
    episodes = [(e["source"], e["start"], e["end"], e["part"], e["parts"]) for e in manifest["episodes"]]
    moving, still = str(moving_episode.resolve()), str(gt_episode.resolve())
    assert episodes == [(moving, 0, 12, 0, 2), (moving, 28, 40, 1, 2), (still, 0, 13, 0, 1)]
    assert [e["frames"] for e in manifest["episodes"]] == [10, 10, 11] and manifest["total_frames"] == 31
    for e in manifest["episodes"][:2]:  # no flagged frame inside: every transition exported is a still one
        assert not any(e["start"] < f < e["end"] for f in FLAGS)
    # The needle was found on the first frame; after the turn and the cut that position is stale.
    assert [e["needle"] for e in manifest["episodes"]] == [True, False, False]


def test_split_actions_come_from_each_stretchs_own_poses(split, moving_episode, gt_episode):
    root, manifest = split
    state, action, index, timestamp = columns(root, "observation.state", "action", "episode_index", "timestamp")
    for i, e in enumerate(manifest["episodes"]):
        folder = moving_episode if e["source"] == str(moving_episode.resolve()) else gt_episode
        labels = stretch_labels(folder, e["start"], e["end"])
        rows = index == i
        assert np.allclose(state[rows], labels.state, atol=1e-6)
        assert np.allclose(action[rows], labels.action, atol=1e-6)
        assert np.allclose(timestamp[rows], np.arange(labels.frames) / 30.0, atol=1e-6)
        # The last action holds still: nothing carries over to the frame after the turn or the cut.
        assert np.allclose(action[rows][-1, :7], [0, 0, 0, 0, 0, 0, 1], atol=1e-6)


def test_split_video_shows_each_stretchs_own_frames(split, moving_episode, moving_clip):
    root, manifest = split
    exported = np.stack(video_frames(root / f"videos/{VIDEO}/chunk-000/file-000.mp4")).astype(int)
    source = video_frames(moving_clip / "video.mp4")
    offset = 0
    for e in manifest["episodes"][:2]:
        picks = e["start"] + stretch_labels(moving_episode, e["start"], e["end"]).track.source_index
        shown = exported[offset:offset + len(picks)]
        assert np.abs(shown - np.stack([source[i] for i in picks]).astype(int)).mean() < 4.0
        offset += len(picks)


def test_split_gr00t_writes_one_episode_per_stretch(moving_episode, tmp_path):
    root = tmp_path / "dataset"
    manifest = export_dataset([moving_episode], root, "gr00t")
    lines = (root / "meta/episodes.jsonl").read_text().splitlines()
    assert [json.loads(line)["length"] for line in lines] == [10, 10]
    for i, e in enumerate(manifest["episodes"]):
        data = pq.read_table(root / f"data/chunk-000/episode_{i:06d}.parquet")
        state, action = (np.array(data[c].to_pylist()) for c in ("observation.state", "action"))
        assert np.allclose(state, stretch_labels(moving_episode, e["start"], e["end"]).state, atol=1e-6)
        assert np.array_equal(action[:-1], state[1:]) and np.array_equal(action[-1], state[-1])
        assert len(video_frames(root / f"videos/chunk-000/{VIDEO}/episode_{i:06d}.mp4")) == data.num_rows
    info = json.loads((root / "meta/info.json").read_text())
    assert info["total_episodes"] == 2 and info["splits"] == {"train": "0:2"}


def test_min_frames_sets_the_shortest_stretch_kept(moving_episode, tmp_path):
    manifest = export_dataset([moving_episode], tmp_path / "ds", "lerobot",
                              config=ExportConfig(min_frames=7))
    assert [(e["start"], e["end"], e["part"], e["parts"]) for e in manifest["episodes"]] == [
        (0, 12, 0, 3), (21, 28, 1, 3), (28, 40, 2, 3)]
    with pytest.raises(ValueError, match=r"'split' leaves nothing to export: no episode has a still stretch of 13 "
                                         r"frames .*frames 12, 13, .*lower --min-frames, or --camera-motion keep"):
        export_dataset([moving_episode], tmp_path / "none", "lerobot", config=ExportConfig(min_frames=13))
    assert not (tmp_path / "none").exists()


def test_drop_leaves_moving_episodes_out(moving_episode, gt_episode, tmp_path):
    config = ExportConfig(camera_motion="drop")
    manifest = export_dataset([moving_episode, gt_episode], tmp_path / "ds", "gr00t", config=config)
    assert [e["source"] for e in manifest["episodes"]] == [str(gt_episode.resolve())]
    assert manifest["config"]["camera_motion"] == "drop" and manifest["total_frames"] == 11
    with pytest.raises(ValueError, match="'drop' leaves nothing to export: every episode has camera motion or a "
                                         "cut .*--camera-motion split exports their still stretches"):
        export_dataset([moving_episode], tmp_path / "none", "lerobot", config=config)
    assert not (tmp_path / "none").exists()


def test_keep_exports_the_whole_episode_as_before(moving_episode, tmp_path):
    kept = export_dataset([moving_episode], tmp_path / "kept", "lerobot", config=ExportConfig(camera_motion="keep"))
    assert [(e["start"], e["end"], e["part"], e["parts"]) for e in kept["episodes"]] == [(0, 40, 0, 1)]
    # The same folder without camera_motion.json (labelled before that stage) counts as still:
    # the default export of it is what every export was before camera motion was known.
    older = tmp_path / "older"
    shutil.copytree(moving_episode, older)
    (older / "camera_motion.json").unlink()
    export_dataset([older], tmp_path / "before", "lerobot")
    assert pq.read_table(tmp_path / "kept" / DATA).equals(pq.read_table(tmp_path / "before" / DATA))
    assert (tmp_path / "kept/meta/info.json").read_text() == (tmp_path / "before/meta/info.json").read_text()
    state, action = columns(tmp_path / "kept", "observation.state", "action")
    assert np.allclose(action, stretch_labels(moving_episode, 0, 40).action, atol=1e-6) and len(state) == 33


def test_split_follows_the_camera_stage_s_own_camera_motion_json(moving_episode, moving_clip, tmp_path):
    from surgvil_label.video.motion import write_camera_motion

    folder = tmp_path / "episode"
    shutil.copytree(moving_episode, folder)
    shutil.copytree(moving_clip / "masks", folder / "masks")  # tool pixels are no background
    motion = json.loads(write_camera_motion(folder).read_text())
    assert 28 in motion["cuts"]
    manifest = export_dataset([folder], tmp_path / "ds", "lerobot")
    expected = still_stretches(40, motion["moved_frames"] + motion["cuts"], 10)
    assert [(e["start"], e["end"]) for e in manifest["episodes"]] == expected
    assert any(e["start"] == 28 for e in manifest["episodes"])


def test_bad_camera_motion_settings_are_refused_with_the_choices():
    with pytest.raises(ValueError, match="camera motion mode must be one of split, drop, keep, got 'zigzag'"):
        ExportConfig(camera_motion="zigzag")
    with pytest.raises(ValueError, match="min_frames must be a whole number of source frames, at least 2"):
        ExportConfig(min_frames=1)


def test_export_cli_takes_the_camera_motion_mode(moving_episode, tmp_path, capsys):
    assert main(["export", str(moving_episode), "--format", "lerobot", "--out", str(tmp_path / "none"),
                 "--camera-motion", "drop"]) == 2
    err = capsys.readouterr().err.strip()
    assert "leaves nothing to export" in err and "\n" not in err and not (tmp_path / "none").exists()
    assert main(["export", str(moving_episode), "--format", "lerobot", "--out", str(tmp_path / "ds"),
                 "--min-frames", "7"]) == 0
    assert "3 episodes, 26 frames (lerobot, speed x1.2, camera motion: split)" in capsys.readouterr().out
