"""Tiny labelled episode folders for the export tests.

`labeled_episode` runs the real pipeline (given masks, so no segmentation) on a short
needle clip; `gt_episode` writes a folder whose poses.json is a synthetic episode's exact
ground truth (no fitting, so it is quick and its values are known exactly); `moving_episode`
is the same over a clip whose endoscope pans and that cuts to a new shot, with
camera_motion.json holding the exact flags of its gt.json.
"""

import json

import pytest

from surgvil_label import pipeline
from surgvil_label.video import Camera


# moving_episode: 40 frames with a needle, a pan and a cut. Seed 6 turns the camera before each
# of frames 12-21 and cuts at frame 28, so the still stretches are 0-12, 21-28 (shorter than
# the default 10 frames) and 28-40.
MOVING = {"frames": 40, "camera_motion": "pan", "cut_at": 28, "seed": 6, "needle": True}


def write_gt_episode(clip, out, task, needle=True):
    """An episode folder over all of `clip`'s frames with the ground truth as poses.json."""
    pipeline.create_episode(out, clip / "video.mp4", "lnd", task, Camera.load(clip / "camera.json"))
    gt = json.loads((clip / "gt.json").read_text())
    for f in gt["frames"]:
        f.update(confidence=1.0, flags=[], quality={"dice": 1.0})
    gt["low_confidence_frames"] = []
    (out / "poses.json").write_text(json.dumps(gt))
    seen = gt["needle"] if needle else None
    (out / "needle.json").write_text(json.dumps({"frame": 0, "needle": seen, "reason": None if seen else "none"}))
    return out


@pytest.fixture(scope="session")
def labeled_episode(synth_episode, tmp_path_factory):
    """A 12-frame 480x270 needle clip (tests/test_pipeline.py's), labelled end to end from its ground-truth masks.

    Smaller frames make the needle's wire too thin for needle.json to find it.
    """
    clip = synth_episode(frames=12, width=480, height=270, needle=True, seed=31)
    out = tmp_path_factory.mktemp("labeled") / "episode"
    pipeline.label(out, clip / "video.mp4", "lnd", "pick up the needle", Camera.load(clip / "camera.json"),
                   masks=clip / "masks")
    return out


@pytest.fixture(scope="session")
def gt_episode(synth_episode, tmp_path_factory):
    """13 frames of another clip (480x270, as one dataset has one frame size), no needle, poses = ground truth."""
    clip = synth_episode(frames=13, width=480, height=270, seed=42)
    return write_gt_episode(clip, tmp_path_factory.mktemp("gt") / "episode", "hand over the needle", needle=False)


def write_gt_camera_motion(clip, out):
    """camera_motion.json in the episode folder `out` with `clip`'s exact gt.json flags."""
    motion = json.loads((clip / "gt.json").read_text())["camera_motion"]
    frames = [{"frame": m["frame"], "rotation_deg": m["rotation_deg"], "moved": m["moved"], "cut": m["cut"]}
              for m in motion]
    (out / "camera_motion.json").write_text(json.dumps({
        "video": str(clip / "video.mp4"), "start": 0, "end": len(frames), "camera_given": True, "frames": frames,
        "moved_frames": [f["frame"] for f in frames if f["moved"]], "cuts": [f["frame"] for f in frames if f["cut"]]}))
    return out


@pytest.fixture(scope="session")
def moving_clip(synth_episode):
    return synth_episode(width=480, height=270, **MOVING)


@pytest.fixture(scope="session")
def moving_episode(moving_clip, tmp_path_factory):
    """MOVING's clip as an episode (poses = ground truth) with its exact camera_motion.json."""
    out = write_gt_episode(moving_clip, tmp_path_factory.mktemp("moving") / "episode", "pass the needle")
    return write_gt_camera_motion(moving_clip, out)
