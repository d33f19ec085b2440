import json

import pytest

from surgvil_label.video import Camera
from surgvil_label.video.motion import camera_motion, write_camera_motion


def estimate(episode, camera=True, masks=True):
    return camera_motion(episode / "video.mp4", 0, None, episode / "masks" if masks else None,
                         camera=Camera.load(episode / "camera.json") if camera else None)


def truth(episode):
    return json.loads((episode / "gt.json").read_text())["camera_motion"]


def precision_recall(pairs, key):
    tp = sum(g[key] and e[key] for g, e in pairs)
    fp = sum(e[key] and not g[key] for g, e in pairs)
    fn = sum(g[key] and not e[key] for g, e in pairs)
    return tp / max(tp + fp, 1), tp / max(tp + fn, 1), tp + fn


def test_a_still_camera_is_never_reported_moving(synth_episode):
    for seed, tools in ((10, 1), (11, 2)):
        frames = estimate(synth_episode(seed=seed, tools=tools))
        assert [f["frame"] for f in frames] == list(range(24))
        assert not any(f["moved"] or f["cut"] for f in frames)
        assert max(f["rotation_deg"] for f in frames) < 0.15


def test_pan_and_shake_are_detected_with_high_precision_and_recall(synth_episode):
    pairs = []
    for motion in ("pan", "shake"):
        for seed, tools in ((10, 1), (11, 2)):
            episode = synth_episode(camera_motion=motion, seed=seed, tools=tools)
            pairs += list(zip(truth(episode), estimate(episode)))
    precision, recall, positives = precision_recall(pairs, "moved")
    assert positives >= 20
    assert precision >= 0.95 and recall >= 0.85
    assert not any(e["cut"] for _, e in pairs)


def test_rotation_estimate_follows_the_true_turn(synth_episode):
    episode = synth_episode(camera_motion="pan", seed=10)
    for g, e in zip(truth(episode), estimate(episode)):
        assert e["rotation_deg"] == pytest.approx(g["rotation_deg"], abs=0.08)


def test_a_cut_is_found_at_its_frame_and_nowhere_else(synth_episode):
    for motion, seed in (("none", 12), ("pan", 13)):
        episode = synth_episode(camera_motion=motion, seed=seed, cut_at=12, tools=2)
        frames = estimate(episode)
        assert [f["frame"] for f in frames if f["cut"]] == [12]
        assert not frames[12]["moved"]


def test_without_intrinsics_or_masks_the_shift_still_flags_the_pan(synth_episode):
    episode = synth_episode(camera_motion="pan", seed=10)
    frames = estimate(episode, camera=False, masks=False)
    assert all("rotation_deg" not in f for f in frames)
    precision, recall, _ = precision_recall(list(zip(truth(episode), frames)), "moved")
    assert precision >= 0.9 and recall >= 0.8


def test_camera_motion_json_is_written_for_an_episode_folder(synth_episode, tmp_path):
    source = synth_episode(camera_motion="pan", seed=10)
    folder = tmp_path / "episode"
    folder.mkdir()
    (folder / "camera.json").write_text((source / "camera.json").read_text())
    (folder / "masks").mkdir()
    for i in range(16):  # an episode's masks count from its first frame
        (folder / "masks" / f"{i:06d}.png").write_bytes((source / "masks" / f"{i + 4:06d}.png").read_bytes())
    episode = {"video": str(source / "video.mp4"), "instrument": "lnd", "task": "t", "start": 4, "end": 20, "fps": 30.0}
    (folder / "episode.json").write_text(json.dumps(episode))
    path = write_camera_motion(folder)
    document = json.loads(path.read_text())
    assert path == folder / "camera_motion.json"
    assert (document["start"], document["end"], document["camera_given"]) == (4, 20, True)
    assert [f["frame"] for f in document["frames"]] == list(range(16))
    assert document["moved_frames"] == [f["frame"] for f in document["frames"] if f["moved"]]
    gt = truth(source)[4:20]
    assert document["moved_frames"] == [i for i, g in enumerate(gt) if g["moved"] and i > 0]
    assert document["cuts"] == []


def test_a_folder_without_an_episode_is_refused(tmp_path):
    with pytest.raises(ValueError, match="no episode.json"):
        write_camera_motion(tmp_path)
