"""The episode pipeline stage by stage, and `surgvil-label label` end to end."""

import json
import shutil

import cv2
import numpy as np
import pytest

from surgvil_label import pipeline
from surgvil_label.cli import main
from surgvil_label.labels import segmenter_note
from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.video import Camera, probe_video

EPISODE_FILES = {"episode.json", "camera.json", "masks", "needle.json", "poses.json", "overlay.mp4", "actions.parquet", "camera_motion.json"}


@pytest.fixture(scope="module")
def needle_clip(synth_episode):
    return synth_episode(frames=12, width=480, height=270, needle=True, seed=31)


@pytest.fixture(scope="module")
def labeled(needle_clip, tmp_path_factory):
    """An episode labeled from the ground-truth masks of frames [2, 10)."""
    out = tmp_path_factory.mktemp("labeled") / "episode"
    masks = tmp_path_factory.mktemp("range-masks")
    for k in range(8):
        shutil.copyfile(needle_clip / "masks" / f"{k + 2:06d}.png", masks / f"{k:06d}.png")
    code = main(["label", str(needle_clip / "video.mp4"), "--instrument", "lnd", "--task", "pick up the needle",
                 "--camera", str(needle_clip / "camera.json"), "--out", str(out), "--start", "2", "--end", "10",
                 "--masks", str(masks)])
    assert code == 0
    return out


def test_label_writes_every_file_of_the_episode_folder(labeled, needle_clip):
    assert EPISODE_FILES <= {p.name for p in labeled.iterdir()}
    episode = pipeline.load_episode(labeled)
    assert (episode.start, episode.end, episode.task, episode.camera_estimated) == (2, 10, "pick up the needle", False)
    assert len(list((labeled / "masks").glob("*.png"))) == 8
    overlay = probe_video(labeled / "overlay.mp4")
    assert overlay.frames == 8 and (overlay.width, overlay.height) == (480, 270)


def test_label_poses_follow_the_ground_truth_of_the_range(labeled, needle_clip):
    poses = json.loads((labeled / "poses.json").read_text())
    gt = json.loads((needle_clip / "gt.json").read_text())
    gt["frames"] = gt["frames"][2:10]
    assert [f["index"] for f in poses["frames"]] == list(range(8))
    errors = pose_errors(poses, gt)
    assert np.median(errors["origin_m"]) < 0.005
    assert np.median(errors["tip_m"]) < 0.008


def test_overlay_outlines_the_fitted_tool(labeled, needle_clip):
    from surgvil_label.video import read_frames

    overlay = next(read_frames(labeled / "overlay.mp4")).astype(int)
    frame = next(read_frames(needle_clip / "video.mp4", 2, 3)).astype(int)
    changed = np.abs(overlay - frame).sum(2) > 60
    tool = cv2.imread(str(labeled / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE) == 1
    ring = cv2.dilate(tool.astype(np.uint8), np.ones((9, 9))) > 0
    assert changed.sum() > 100
    assert (changed & ring).sum() > 0.8 * changed.sum()  # drawn around the tool, not elsewhere


def test_a_stage_runs_again_alone_and_a_failed_stage_keeps_the_earlier_files(labeled, tmp_path):
    episode = tmp_path / "copy"
    shutil.copytree(labeled, episode)
    before = (episode / "poses.json").read_text()
    pipeline.run_needle(episode)
    assert (episode / "needle.json").exists()
    shutil.rmtree(episode / "masks")
    with pytest.raises(ValueError, match="masks"):
        pipeline.run_fit(episode)
    assert (episode / "poses.json").read_text() == before


def test_without_a_camera_the_intrinsics_are_estimated_and_marked(needle_clip, tmp_path):
    episode = pipeline.create_episode(tmp_path / "e", needle_clip / "video.mp4", "mcs", "cut", start=0, end=4)
    assert episode.camera_estimated
    assert Camera.load(tmp_path / "e" / "camera.json").width == 480


@pytest.mark.parametrize("change, message", [
    ({"instrument": "scalpel"}, "unknown instrument"),
    ({"task": "  "}, "task is empty"),
    ({"end": 99}, "outside the video"),
    ({"camera": Camera.from_fov(640, 480)}, "640x480"),
])
def test_bad_episode_inputs_are_refused_before_anything_is_written(needle_clip, tmp_path, change, message):
    arguments = {"video": needle_clip / "video.mp4", "instrument": "lnd", "task": "t", **change}
    with pytest.raises(ValueError, match=message):
        pipeline.create_episode(tmp_path / "e", **arguments)
    assert not (tmp_path / "e").exists()


def test_label_cli_refuses_a_used_folder_and_missing_masks(needle_clip, tmp_path, capsys):
    used = tmp_path / "used"
    used.mkdir()
    (used / "notes.txt").write_text("keep")
    common = [str(needle_clip / "video.mp4"), "--instrument", "lnd", "--task", "t"]
    assert main(["label", *common, "--out", str(used)]) == 2
    assert "not empty" in capsys.readouterr().err
    assert main(["label", *common, "--out", str(tmp_path / "new"), "--masks", str(tmp_path / "none")]) == 2
    assert "no such folder of masks" in capsys.readouterr().err
    assert (used / "notes.txt").read_text() == "keep"


def test_label_segments_the_video_itself_when_no_masks_are_given(synth_episode, tmp_path):
    clip = synth_episode(frames=6, width=480, height=270, needle=True, seed=800501)
    out = tmp_path / "episode"
    code = main(["label", str(clip / "video.mp4"), "--instrument", "lnd", "--task", "pick up the needle",
                 "--camera", str(clip / "camera.json"), "--out", str(out)])
    assert code == 0
    assert EPISODE_FILES <= {p.name for p in out.iterdir()}
    predicted = cv2.imread(str(out / "masks" / "000003.png"), cv2.IMREAD_GRAYSCALE) == 1
    truth = cv2.imread(str(clip / "masks" / "000003.png"), cv2.IMREAD_GRAYSCALE) == 1
    assert (predicted & truth).sum() / (predicted | truth).sum() > 0.8
    poses = json.loads((out / "poses.json").read_text())
    assert len(poses["frames"]) == 6
    # The segmenter's masks come out wider: the fit took its edge figure from their note, and
    # did not follow their axes' tilt.
    assert poses["fit"]["config"]["mask_edge_px"] == segmenter_note(out / "masks")["tool_edge_px"] > 0
    assert poses["fit"]["config"]["follow_axis_tilt"] is False


def test_with_a_target_only_that_instrument_is_left_for_the_fit(synth_episode, tmp_path):
    clip = synth_episode(frames=10, tools=2, seed=12)
    folder = tmp_path / "ep"
    pipeline.create_episode(folder, clip / "video.mp4", "lnd", "pick up the needle", Camera.load(clip / "camera.json"),
                            target="auto")
    pipeline.import_masks(folder, clip / "masks")
    report = pipeline.run_instances(folder)
    assert len(report["tracks"]) == 2 and report["chosen_by"] == "auto"
    import cv2

    kept = cv2.imread(str(folder / "masks" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    everything = cv2.imread(str(folder / "masks_all" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    assert 0 < (kept == 1).sum() < (everything == 1).sum()
    with pytest.raises(ValueError, match="X,Y"):
        pipeline.create_episode(tmp_path / "bad", clip / "video.mp4", "lnd", "t", target="the left one")
    assert not (tmp_path / "bad").exists()


def test_a_cut_splits_the_episode_into_shots_each_fitted_afresh(synth_episode, tmp_path):
    clip = synth_episode(frames=12, width=480, height=270, cut_at=6, seed=41)
    folder = tmp_path / "ep"
    pipeline.label(folder, clip / "video.mp4", "lnd", "pick up the needle", Camera.load(clip / "camera.json"),
                   masks=clip / "masks", target="auto")
    assert json.loads((folder / "camera_motion.json").read_text())["cuts"] == [6]
    shots = json.loads((folder / "instances.json").read_text())["shots"]
    assert [(s["start"], s["end"]) for s in shots] == [(0, 6), (6, 12)]
    poses = json.loads((folder / "poses.json").read_text())
    assert poses["fit"]["cuts"] == [6]
    gt = json.loads((clip / "gt.json").read_text())
    # The tool jumps at the cut; tracked on from the first shot the second would start far off.
    errors = pose_errors({**poses, "frames": poses["frames"][6:]}, {**gt, "frames": gt["frames"][6:]})
    assert np.median(errors["origin_m"]) < 0.005
    assert np.median([f["quality"]["iou"] for f in poses["frames"][6:]]) > 0.8
    summary = pipeline.quality_summary(folder)
    assert summary["cuts"] == [6] and summary["target_touching"] == []  # one instrument: nothing to split


def test_frames_touching_another_instrument_are_summarised_as_runs():
    assert pipeline._runs([0, 1, 2, 5, 7, 8]) == [[0, 2], [5, 5], [7, 8]]
    assert pipeline._runs([]) == []
