import filecmp
import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from surgvil_label.instruments import load_instrument
from surgvil_label.synth import SynthConfig, synthesize_episode
from surgvil_label.video import Camera, probe_video, read_frames


def load(episode: Path):
    gt = json.loads((episode / "gt.json").read_text())
    masks = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted((episode / "masks").glob("*.png"))]
    return gt, Camera.load(episode / "camera.json"), masks


def configuration(frame):
    T = torch.tensor([frame["T_camera_shaft"]], dtype=torch.float64)
    joints = torch.tensor([[frame["joints"][k] for k in ("pitch", "yaw", "jaw")]], dtype=torch.float64)
    return T, joints


@pytest.mark.parametrize("instrument", ["lnd", "mcs"])
def test_files_and_frame_counts_agree(synth_episode, instrument):
    episode = synth_episode(instrument=instrument)
    gt, camera, masks = load(episode)
    info = probe_video(episode / "video.mp4")
    assert info.codec == "h264" and (info.width, info.height) == (320, 180) and info.fps == 30.0
    assert info.frames == len(masks) == len(gt["frames"]) == 24
    assert [f["index"] for f in gt["frames"]] == list(range(24))
    assert gt["instrument"] == instrument and gt["camera"] == camera.to_dict()
    for mask in masks:
        assert mask.dtype == np.uint8 and mask.shape == (180, 320)
        assert set(np.unique(mask)) <= {0, 1}
    frame = gt["frames"][0]
    assert np.allclose(np.array(frame["T_camera_tool"])[3], [0, 0, 0, 1])
    assert set(frame["joints"]) == {"pitch", "yaw", "jaw"}


@pytest.mark.parametrize("instrument", ["lnd", "mcs"])
def test_projected_tip_lies_on_the_tool(synth_episode, instrument):
    episode = synth_episode(instrument=instrument)
    gt, camera, masks = load(episode)
    tool = load_instrument(instrument)
    for frame, mask in zip(gt["frames"], masks):
        T, joints = configuration(frame)
        tip = tool.tip_camera(T, joints).numpy()
        np.testing.assert_allclose(tip[0], frame["tip_camera"], atol=1e-9)
        u, v = camera.project(tip)[0]
        ys, xs = np.nonzero(mask == 1)
        distance = np.min(np.hypot(xs - u, ys - v))
        # The tip sits on the jaw bisector: between the blade tips when the jaw is open.
        gap = camera.fx * 0.0155 * math.sin(frame["joints"]["jaw"] / 2) / tip[0, 2]
        assert distance <= 1.5 + gap


@pytest.mark.parametrize("instrument", ["lnd", "mcs"])
def test_projected_shaft_axis_runs_through_shaft_pixels(synth_episode, instrument):
    episode = synth_episode(instrument=instrument)
    gt, camera, masks = load(episode)
    along = np.linspace(-0.3, -0.012, 300)
    hits = total = 0
    for frame, mask in zip(gt["frames"], masks):
        T = np.array(frame["T_camera_shaft"])
        axis = T[:3, 3] + along[:, None] * T[:3, 2]
        axis = axis[axis[:, 2] > 0.02]
        uv = np.round(camera.project(axis)).astype(int)
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
        hits += int((mask[uv[inside, 1], uv[inside, 0]] == 1).sum())
        total += int(inside.sum())
    assert total > 500
    assert hits / total > 0.99


def test_shaft_enters_from_an_image_border(synth_episode):
    gt, camera, masks = load(synth_episode())
    for mask in masks:
        border = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
        assert (border == 1).any()


def test_same_seed_gives_identical_files(tmp_path):
    config = SynthConfig(frames=6, width=160, height=96, seed=11, needle=True)
    synthesize_episode(tmp_path / "a", config)
    synthesize_episode(tmp_path / "b", config)
    synthesize_episode(tmp_path / "c", SynthConfig(frames=6, width=160, height=96, seed=12, needle=True))
    names = ["video.mp4", "camera.json", "gt.json"] + [f"masks/{i:06d}.png" for i in range(6)]
    match, mismatch, errors = filecmp.cmpfiles(tmp_path / "a", tmp_path / "b", names, shallow=False)
    assert mismatch == [] and errors == [] and len(match) == len(names)
    assert not filecmp.cmp(tmp_path / "a" / "video.mp4", tmp_path / "c" / "video.mp4", shallow=False)


def test_needle_is_labelled_and_its_ground_truth_matches_the_mask(synth_episode):
    gt, camera, masks = load(synth_episode(needle=True, seed=5))
    needle = gt["needle"]
    assert set(np.unique(masks[0])) == {0, 1, 2}
    (u, v), (tu, tv) = needle["center_px"], needle["tangent_px"]
    assert math.isclose(math.hypot(tu, tv), 1.0, rel_tol=1e-5)
    ys, xs = np.nonzero(masks[0] == 2)
    near = np.hypot(xs - u, ys - v) < 6
    assert near.sum() >= 4  # the arc's midpoint is on needle pixels
    # The needle pixels around the midpoint run along the recorded tangent.
    points = np.stack([xs[near], ys[near]], axis=1).astype(float)
    _, _, axes = np.linalg.svd(points - points.mean(axis=0))
    assert abs(axes[0] @ [tu, tv]) > 0.9


def test_video_shows_the_tool_where_the_mask_says(synth_episode):
    episode = synth_episode(instrument="lnd")
    _, _, masks = load(episode)
    frames = list(read_frames(episode / "video.mp4"))
    for frame, mask in zip(frames, masks):
        hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
        # The instrument is grey or dark, the tissue saturated red/pink/yellow.
        assert hsv[..., 1][mask == 1].mean() < hsv[..., 1][mask == 0].mean() - 40


def test_border_occlusion_hides_the_tool_in_the_mask(synth_episode):
    occluded = load(synth_episode(border_occlusion=True, seed=2))[2]
    clear = load(synth_episode(border_occlusion=False, seed=2))[2]
    assert sum(int((m == 1).sum()) for m in occluded) < sum(int((m == 1).sum()) for m in clear)


def test_bad_config_is_refused_with_the_reason():
    with pytest.raises(ValueError, match="even and at least 64x64"):
        SynthConfig(width=321)
    with pytest.raises(ValueError, match="unknown instrument 'hook'"):
        SynthConfig(instrument="hook")
    with pytest.raises(ValueError, match="frames must be >= 1"):
        SynthConfig(frames=0)


def test_existing_folder_is_kept_and_a_failed_run_leaves_nothing(tmp_path):
    out = tmp_path / "ep"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="pass --overwrite"):
        synthesize_episode(out, SynthConfig(frames=2, width=96, height=64))
    assert (out / "keep.txt").read_text() == "mine"

    def fail(done, total):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        synthesize_episode(tmp_path / "new", SynthConfig(frames=4, width=96, height=64), progress=fail)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep"]
