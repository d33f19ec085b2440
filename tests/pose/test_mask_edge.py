"""A segmenter's masks come out wider than the tool: the fit takes their edge back by the figure
their folder's note gives (`FitConfig.mask_edge_px`), or the depth comes out too near."""

import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from surgvil_label.labels import SEGMENTER_NOTE, segmenter_note
from surgvil_label.pose.shaft import shaft_axis_from_mask
from surgvil_label.pose.targets import shifted_coverage
from surgvil_label.video import Camera

CLI = [sys.executable, "-m", "surgvil_label.cli"]


def widened(mask: np.ndarray) -> np.ndarray:
    """The mask one pixel wider on every side, as a segmenter's edge a pixel out."""
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    return cv2.dilate(mask.astype(np.uint8), cross).astype(bool)


def test_shifted_coverage_moves_a_binary_edge_by_a_fraction_of_a_pixel():
    mask = np.zeros((60, 80), bool)
    mask[10:40, 20:70] = True
    perimeter = 2 * (30 + 50)
    np.testing.assert_array_equal(shifted_coverage(mask, 0.0), mask.astype(np.float32))
    inward = shifted_coverage(mask, 0.25)
    assert inward[25, 19] == 0.0 and inward[25, 20] == pytest.approx(0.75) and inward[25, 21] == 1.0
    assert mask.sum() - inward.sum() == pytest.approx(0.25 * perimeter, rel=0.05)  # corners aside
    outward = shifted_coverage(mask, -0.5)
    assert outward[25, 19] == pytest.approx(0.5) and outward[25, 18] == 0.0
    assert outward.sum() - mask.sum() == pytest.approx(0.5 * perimeter, rel=0.05)
    # A mask one pixel wider, taken back by one pixel, is the mask again (but at its four corners).
    back = shifted_coverage(widened(mask), 1.0)
    assert np.count_nonzero((back > 0.5) != mask) == 4 and back.sum() == pytest.approx(mask.sum(), abs=4)


def test_the_shaft_axis_takes_back_a_wider_edge(synth_episode):
    episode = synth_episode(frames=4, width=960, height=540, seed=9, instrument="lnd")
    K = Camera.load(episode / "camera.json").K
    gt = json.loads((episode / "gt.json").read_text())

    def distance(origin, direction):  # of the axis line from the camera centre: the silhouette lines set it
        return np.linalg.norm(np.cross(origin, direction))

    for frame in gt["frames"]:
        tool = cv2.imread(str(episode / "masks" / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE) == 1
        T = np.array(frame["T_camera_shaft"])
        exact, naive, taken_back = (distance(a.origin, a.direction) - distance(T[:3, 3], T[:3, 2]) for a in (
            shaft_axis_from_mask(tool, K), shaft_axis_from_mask(widened(tool), K),
            shaft_axis_from_mask(widened(tool), K, edge_px=1.0)))
        assert naive < exact - 0.0005  # two pixels wider: the shaft seems nearer
        assert abs(taken_back - exact) < 0.25 * abs(naive - exact)


def test_a_folder_without_a_note_has_none_and_a_broken_note_is_named(tmp_path):
    assert segmenter_note(tmp_path) is None
    (tmp_path / SEGMENTER_NOTE).write_text(json.dumps({"checkpoint": "s.safetensors", "tool_edge_px": 0.3}))
    assert segmenter_note(tmp_path) == {"checkpoint": "s.safetensors", "tool_edge_px": 0.3}
    for broken in ("{not json", "[]", '{"tool_edge_px": "wide"}'):
        (tmp_path / SEGMENTER_NOTE).write_text(broken)
        with pytest.raises(ValueError, match=f"{SEGMENTER_NOTE}: unreadable"):
            segmenter_note(tmp_path)


@pytest.mark.slow
def test_a_fit_takes_back_the_edge_its_masks_note_gives(synth_episode, tmp_path):
    episode = synth_episode(instrument="lnd", frames=8, width=960, height=540, seed=8)
    masks = tmp_path / "masks"
    masks.mkdir()
    for path in sorted((episode / "masks").glob("*.png")):
        labels = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        cv2.imwrite(str(masks / path.name), np.where(widened(labels == 1), 1, labels).astype(np.uint8))
    (masks / SEGMENTER_NOTE).write_text(json.dumps({"checkpoint": "test", "tool_edge_px": 1.0}))
    truth = np.array([f["T_camera_tool"][2][3] for f in json.loads((episode / "gt.json").read_text())["frames"]])
    bias = {}
    for name, extra in (("note", []), ("overridden", ["--mask-edge", "0"])):
        out = tmp_path / f"{name}.json"
        result = subprocess.run([*CLI, "fit", str(episode / "video.mp4"), "--instrument", "lnd", "--camera",
                                 str(episode / "camera.json"), "--masks", str(masks), "--out", str(out), *extra],
                                capture_output=True, text=True, timeout=900)
        assert result.returncode == 0, result.stderr
        poses = json.loads(out.read_text())
        assert poses["fit"]["config"]["mask_edge_px"] == (1.0 if name == "note" else 0.0)
        assert poses["fit"]["config"]["follow_axis_tilt"] is False  # a segmenter's masks, by their note
        bias[name] = np.median([f["T_camera_tool"][2][3] for f in poses["frames"]] - truth)
    assert bias["overridden"] < -0.002  # the wider masks, taken as they are, pull the tool nearer
    assert abs(bias["note"]) < 0.3 * abs(bias["overridden"])


def test_imported_masks_and_the_instances_stage_keep_the_note(synth_episode, tmp_path):
    from surgvil_label import pipeline

    clip = synth_episode(frames=10, tools=2, seed=12)
    masks = tmp_path / "segmented"
    shutil.copytree(clip / "masks", masks)
    (masks / SEGMENTER_NOTE).write_text(json.dumps({"checkpoint": "test", "tool_edge_px": 0.3}))
    folder = tmp_path / "ep"
    pipeline.create_episode(folder, clip / "video.mp4", "lnd", "t", Camera.load(clip / "camera.json"), target="auto")
    pipeline.import_masks(folder, masks)
    assert segmenter_note(folder / "masks")["tool_edge_px"] == 0.3
    pipeline.run_instances(folder)
    assert segmenter_note(folder / "masks") == segmenter_note(folder / "masks_all") == segmenter_note(masks)
