"""Instance tracking of several instruments: crossings, disappearances, the target choice and the episode files."""

import json

import cv2
import numpy as np
import pytest

from surgvil_label.segment.instance_folder import MARKER, target_labels, write_instances
from surgvil_label.segment._shaft_entries import _border_runs, _shaft_band
from surgvil_label.segment.instances import (InstanceConfig, backward_ids, choose_target, identity_switches,
                                             instruments_apart, parse_target, touching_tracks, track_instances)

H, W = 120, 160


def shaft(tip, angle_deg, width=12):
    """A shaft (H, W) bool from `tip` (x, y) px back out of the image along `angle_deg` (0 = +x, y down)."""
    a = np.radians(angle_deg)
    base = (int(tip[0] + 400 * np.cos(a)), int(tip[1] + 400 * np.sin(a)))
    mask = np.zeros((H, W), np.uint8)
    cv2.line(mask, (int(tip[0]), int(tip[1])), base, 1, width)
    return mask > 0


def paint(tools):
    """True ids (H, W) uint8 of masks listed back to front (later ones occlude earlier ones); None = not in view."""
    ids = np.zeros((H, W), np.uint8)
    for k, mask in enumerate(tools, start=1):
        if mask is not None:
            ids[mask] = k
    return ids


def crossing_clip(frames=25):
    """Tool 1 moves right, tool 2 left, their shafts crossing in an X that slides out of the bottom edge."""
    return [paint([shaft((20 + 5 * t, 40), 120), shaft((140 - 5 * t, 50), 60)]) for t in range(frames)]


def majority(pred, gt, k):
    values = pred[gt == k]
    values = values[values > 0]
    return int(np.bincount(values).argmax()) if len(values) else 0


def ids_kept(pred, gt, k):
    """Whether true instrument k carries one predicted id, its own, in every frame it is seen."""
    ids = {majority(p, g, k) for p, g in zip(pred, gt) if (g == k).any()}
    return len(ids) == 1 and 0 not in ids


def iou(a, b):
    return np.count_nonzero(a & b) / max(np.count_nonzero(a | b), 1)


def test_crossing_shafts_keep_their_ids():
    gt = crossing_clip()
    pred = list(track_instances(g > 0 for g in gt))
    merged = [t for t, g in enumerate(gt) if cv2.connectedComponents((g > 0).astype(np.uint8))[0] == 2]
    assert len(merged) >= 5, "the clip must contain frames where the shafts touch"
    assert ids_kept(pred, gt, 1) and ids_kept(pred, gt, 2)
    assert majority(pred[0], gt[0], 1) != majority(pred[0], gt[0], 2)
    assert identity_switches(pred, gt) == 0
    # Inside the crossing the blob is split close to the truth, not just labelled by its majority.
    assert min(iou(pred[t] == k, gt[t] == k) for t in merged for k in (1, 2)) > 0.8
    assert all(set(np.unique(p)) == {0, 1, 2} and p.dtype == np.uint8 for p in pred)


def test_pivoting_shafts_that_cross_keep_their_ids():
    """Shafts through fixed ports (pivots outside the image) sweep across each other and back."""
    gt = []
    for t in range(30):
        swing = 30 * np.sin(np.pi * t / 29)  # degrees
        gt.append(paint([shaft((50 + 2 * swing, 60), 135 - swing), shaft((110 - 2 * swing, 60), 45 + swing, 10)]))
    pred = list(track_instances(g > 0 for g in gt))
    assert identity_switches(pred, gt) == 0
    assert ids_kept(pred, gt, 1) and ids_kept(pred, gt, 2)


def test_an_instrument_out_of_view_for_5_frames_keeps_its_id_and_a_new_one_gets_the_next():
    gt = []
    for t in range(24):
        tools = [shaft((30 + t, 40), 150), None if 8 <= t < 13 else shaft((120 - t, 60), 30), None]
        if t >= 18:
            tools[2] = shaft((80, 20), 270, 8)  # a third instrument from the top
        gt.append(paint(tools))
    pred = list(track_instances(g > 0 for g in gt))
    assert identity_switches(pred, gt) == 0
    assert ids_kept(pred, gt, 1) and ids_kept(pred, gt, 2) and ids_kept(pred, gt, 3)
    hidden = majority(pred[0], gt[0], 2)
    assert all(not (p == hidden).any() for p in pred[8:13])
    assert majority(pred[18], gt[18], 3) == 3  # a newcomer gets the next id, not a finished one's


def test_instruments_touching_from_the_first_frame_are_told_apart_by_where_they_enter():
    """Three shafts meeting in the middle, from the left, the bottom right and the top: one blob, no history."""
    gt = [paint([shaft((78 + t, 60), 170), shaft((84 + t, 62), 30, 10), shaft((80 + t, 56), 280, 8)]) for t in range(6)]
    assert cv2.connectedComponents((gt[0] > 0).astype(np.uint8))[0] == 2
    pred = list(track_instances(g > 0 for g in gt))
    assert all(ids_kept(pred, gt, k) for k in (1, 2, 3)) and identity_switches(pred, gt) == 0
    assert min(iou(pred[t] == majority(pred[t], gt[t], k), gt[t] == k) for t in range(6) for k in (1, 2, 3)) > 0.7


def instrument(tip, angle_deg, width):
    """An instrument (H, W) bool: jaws (a third of the shaft's width) at `tip`, a clevis (3/4 of it), then the shaft."""
    a = np.radians(angle_deg)
    back = np.array([np.cos(a), np.sin(a)])
    jaws, clevis = np.asarray(tip) + 1.2 * width * back, np.asarray(tip) + 1.7 * width * back
    mask = np.zeros((H, W), np.uint8)
    for start, end, w in ((tip, jaws, width // 3), (jaws, clevis, 3 * width // 4)):
        cv2.line(mask, tuple(int(v) for v in start), tuple(int(v) for v in end), 1, w)
    return (mask > 0) | shaft(clevis, angle_deg, width)


def test_instruments_meeting_tip_to_tip_keep_the_boundary_between_them():
    """Nearly collinear shafts from opposite borders, jaws touching, the meeting point sliding right and back."""
    gt = []
    for t in range(30):
        x = 70 + 12 * np.sin(np.pi * t / 29)
        gt.append(paint([instrument((x, 60), 181, 14), instrument((x + 2, 59), 359, 10)]))
    assert all(cv2.connectedComponents((g > 0).astype(np.uint8))[0] == 2 for g in gt), "the tips must touch"
    pred = list(track_instances(g > 0 for g in gt))
    assert ids_kept(pred, gt, 1) and ids_kept(pred, gt, 2) and identity_switches(pred, gt) == 0
    # The boundary does not drift: each track keeps its own instrument, jaws included, to the end
    # (the first frame, with no history, is split by where the shafts enter, a little less closely).
    ious = [min(iou(p == majority(pred[0], gt[0], k), g == k) for k in (1, 2)) for p, g in zip(pred, gt)]
    assert ious[0] > 0.8 and min(ious[1:]) > 0.88


def left_shaft_band(comp, own, foreign):
    """The band of the shaft entering `comp` at the left border, its axis fitted to `own`."""
    config = InstanceConfig()
    runs = _border_runs(comp, max(3, int(config.entry_min_frac * H)), int(config.entry_inset_frac * H))
    return _shaft_band(comp, min(runs, key=lambda run: run.mean(0)[0]), own, config, foreign)


def test_a_shaft_band_ends_where_it_runs_on_into_another_instrument_met_in_line():
    """Two shafts of one width meeting end to end on one line are one straight bar: edges alone cannot end
    the first; the second's expected place does. Another crossing over it does not end it."""
    bar = np.zeros((H, W), bool)
    bar[54:66, :] = True
    left, right = bar & (np.arange(W) < 80), bar & (np.arange(W) >= 80)
    assert np.nonzero(left_shaft_band(bar, left, None))[1].max() == W - 1  # without: it runs on to the border
    band = left_shaft_band(bar, left, right)
    assert np.array_equal(band, left)
    crossing = np.zeros((H, W), bool)
    crossing[:, 74:86] = True
    band = left_shaft_band(bar | crossing, left, crossing)
    assert np.nonzero(band)[1].max() == W - 1 and np.array_equal(band & ~crossing, bar & ~crossing)


@pytest.mark.slow
def test_a_target_met_end_to_end_in_a_synthetic_episode_keeps_its_pixels(tmp_path):
    """Development episode 600002 (2 tools): the other needle driver meets the primary one nearly in line, and
    its shaft's band once ran on along the primary's shaft and took it whole from frame 20 on."""
    from surgvil_label.synth import SynthConfig, synthesize_episode

    synthesize_episode(tmp_path, SynthConfig(instrument="lnd", frames=60, seed=600002, tools=2))
    gt = [cv2.imread(str(tmp_path / "instances" / f"{t:06d}.png"), cv2.IMREAD_GRAYSCALE) for t in range(60)]
    pred = list(track_instances(g > 0 for g in gt))
    primary = majority(pred[0], gt[0], 1)
    ious = [iou(p == primary, g == 1) for p, g in zip(pred, gt)]
    assert min(ious) > 0.5 and np.mean(ious) > 0.85


def test_specks_are_dropped_and_thin_parts_kept_with_their_instrument():
    jaw = np.zeros((H, W), np.uint8)
    cv2.line(jaw, (80, 60), (100, 55), 1, 1)  # 1 px wide: the opening removes it
    tool = shaft((80, 60), 180) | (jaw > 0)
    tool[5:7, 5:7] = True  # a 2x2 speck
    ids = next(track_instances([tool]))
    assert ids[5, 5] == 0 and (ids[jaw > 0] == 1).all()
    assert set(np.unique(ids)) == {0, 1}


def test_identity_switches_counts_a_swap():
    gt = crossing_clip(6)
    swapped = [g if t < 3 else np.choose(g, [0, 2, 1]).astype(np.uint8) for t, g in enumerate(gt)]
    assert identity_switches(gt, gt) == 0
    assert identity_switches(swapped, gt) == 2  # both instruments change id once


def test_choose_target_by_point_auto_and_refusals():
    first = paint([shaft((40, 40), 120), shaft((120, 50), 60)])
    assert choose_target(first, {1: 10, 2: 12}, (40, 45)) == 1
    assert choose_target(first, {1: 10, 2: 12}, (125, 40)) == 2  # just off the tip: nearest within 20 px
    assert choose_target(first, {1: 10, 2: 12}, "auto") == 2  # visible longest
    assert choose_target(first, {1: 12, 2: 12}, "auto") == 1  # ties: the earlier id
    with pytest.raises(ValueError, match=r"no instrument within 20 px.*1 at \("):
        choose_target(first, {1: 10, 2: 12}, (80, 5))
    with pytest.raises(ValueError, match="outside the 160x120 first frame"):
        choose_target(first, {1: 10, 2: 12}, (200, 5))
    with pytest.raises(ValueError, match="no instrument in any mask"):
        choose_target(np.zeros_like(first), {}, "auto")
    assert parse_target(" AUTO ") == "auto" and parse_target("410,220") == (410, 220)
    for bad in ("left one", "1,2,3", "inf,2"):
        with pytest.raises(ValueError, match="give 'auto' or a point X,Y"):
            parse_target(bad)


@pytest.fixture
def two_tool_episode(synth_episode, tmp_path):
    """An episode folder of a tiny video whose masks are replaced by the crossing clip (plus a needle)."""
    from surgvil_label import pipeline
    from surgvil_label.video import Camera

    clip = synth_episode(frames=12, width=W, height=H, seed=5)
    folder = tmp_path / "episode"
    pipeline.create_episode(folder, clip / "video.mp4", "lnd", "pick up the needle",
                            Camera.load(clip / "camera.json"))
    (folder / "masks").mkdir()
    gt = crossing_clip(12)
    for t, g in enumerate(gt):
        labels = (g > 0).astype(np.uint8)
        labels[5:8, 60:100] = 2  # needle pixels stay needle
        cv2.imwrite(str(folder / "masks" / f"{t:06d}.png"), labels)
    return folder, gt


def read_all(folder):
    return [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in sorted(folder.glob("*.png"))]


def test_write_instances_keeps_only_the_target_as_tool(two_tool_episode):
    folder, gt = two_tool_episode
    original = read_all(folder / "masks")
    document = write_instances(folder, (135, 55))
    assert document["target"] == 2 and document["chosen_by"] == "point" and document["point"] == [135, 55]
    assert [t["id"] for t in document["tracks"]] == [1, 2]
    assert all(t["frames_visible"] == 12 and (t["first"], t["last"]) == (0, 11) for t in document["tracks"])
    assert document["target_touching_frames"] == []  # the shafts cross only after frame 11
    assert json.loads((folder / "instances.json").read_text()) == document
    assert [np.array_equal(a, b) for a, b in zip(read_all(folder / "masks_all"), original)] == [True] * 12
    masks, instances = read_all(folder / "masks"), read_all(folder / "instances")
    assert len(masks) == len(instances) == 12 and (folder / "masks" / MARKER).exists()
    for m, ids, g, o in zip(masks, instances, gt, original):
        assert not (m == 1)[ids != 2].any()  # tool = the target instance, nothing else
        assert np.array_equal((m == 1) | (m == 3), o == 1)  # every other instrument pixel is "other"
        assert np.array_equal(m == 2, o == 2)  # needle untouched
        assert iou(m == 1, g == 2) > 0.7
    assert not any(p.name.endswith(".partial") for p in folder.iterdir())


def test_target_pixels_next_to_another_instrument_are_left_to_neither():
    labels = np.zeros((40, 100), np.uint8)
    labels[10:30, :] = 1
    ids = np.where(labels == 1, 1, 0).astype(np.uint8)
    ids[:, 50:] *= 2  # two instruments meeting at x = 50
    out = target_labels(labels, ids, 1, margin=0.05)  # 5 px of 100
    assert (out[20, :45] == 1).all() and (out[20, 45:] == 3).all()
    assert np.array_equal(target_labels(labels, ids, 1, margin=0.0)[20], np.where(np.arange(100) < 50, 1, 3))
    assert (target_labels(labels, ids, None)[labels == 1] == 3).all()  # a shot without a target


def test_write_instances_again_starts_from_the_originals(two_tool_episode):
    folder, gt = two_tool_episode
    original = read_all(folder / "masks")
    write_instances(folder, (135, 55))
    document = write_instances(folder, "auto")
    assert document["target"] == 1 and document["chosen_by"] == "auto" and document["point"] is None
    assert [np.array_equal(a, b) for a, b in zip(read_all(folder / "masks_all"), original)] == [True] * 12
    assert all(iou(m == 1, g == 1) > 0.8 for m, g in zip(read_all(folder / "masks"), gt))


def test_write_instances_refuses_a_point_off_the_instruments_and_changes_nothing(two_tool_episode):
    folder, _ = two_tool_episode
    original = read_all(folder / "masks")
    with pytest.raises(ValueError, match="no instrument within 20 px"):
        write_instances(folder, (80, 5))
    assert [np.array_equal(a, b) for a, b in zip(read_all(folder / "masks"), original)] == [True] * 12
    assert not (folder / "masks_all").exists() and not (folder / "instances").exists()


def opening_clip(frames=12, touching=6):
    """Two instruments meeting tip to tip for the first `touching` frames, then drawing apart."""
    gt = []
    for t in range(frames):
        gap = 0 if t < touching else 4 * (t - touching + 1)
        gt.append(paint([instrument((75 - gap / 2, 60), 181, 14), instrument((77 + gap / 2, 59), 359, 10)]))
    return gt


def test_a_shot_opening_with_instruments_touching_is_split_from_the_first_frame_they_are_apart(two_tool_episode):
    folder, _ = two_tool_episode
    gt = opening_clip()
    for t, g in enumerate(gt):
        cv2.imwrite(str(folder / "masks" / f"{t:06d}.png"), (g > 0).astype(np.uint8))
    forward = list(track_instances(g > 0 for g in gt))
    assert [instruments_apart(p) for p in forward] == [False] * 6 + [True] * 6
    document = write_instances(folder, (40, 60))
    assert document["target"] == 1 and [t["id"] for t in document["tracks"]] == [1, 2]
    assert document["target_touching_frames"] == [0, 1, 2, 3, 4, 5]  # where the split is the tracker's guess
    instances = read_all(folder / "instances")
    assert [np.array_equal(a, b) for a, b in zip(instances[6:], forward[6:])] == [True] * 6  # apart: as tracked
    split = [min(iou(p == k, g == k) for k in (1, 2)) for p, g in zip(instances, gt)]
    by_entries = [min(iou(p == k, g == k) for k in (1, 2)) for p, g in zip(forward, gt)]
    # Tracked back from frame 6 rather than split by where the shafts enter (frame 0: 0.81).
    assert min(split[:6]) > 0.9 and by_entries[0] < 0.85
    # The target's tool pixels are its own; those next to the other instrument are left to neither.
    masks = read_all(folder / "masks")
    assert all(iou(m == 1, g == 1) > 0.8 and not ((m == 1) & (g != 1)).any() for m, g in zip(masks, gt))


def test_instruments_apart_and_backward_ids():
    ids = np.zeros((10, 20), np.uint8)
    ids[2:5, 1:6], ids[2:5, 10:15] = 1, 2
    assert instruments_apart(ids) and instruments_apart(np.zeros_like(ids))
    bridged, touching = ids.copy(), ids.copy()
    bridged[2, 6:10] = 2  # a pixel wide: the tracker's opening breaks it
    touching[2:5, 6:10] = 2
    assert instruments_apart(bridged) and not instruments_apart(touching)
    touching[7:9, 1:4] = 3  # a third instrument, apart from both
    assert touching_tracks(touching) == {1, 2} and touching_tracks(bridged) == set()
    backward = np.where(ids == 1, 7, np.where(ids == 2, 3, 0)).astype(np.uint8)
    backward[7:9, 1:4] = 9  # only the backward pass sees it
    assert backward_ids(ids, backward, next_id=5) == {7: 1, 3: 2, 9: 5}


def cut_clip():
    """Six frames of two crossing shafts, then a new shot: one long shaft that stays, one that leaves."""
    first = crossing_clip(6)
    second = [paint([shaft((60, 90), 200), shaft((100, 30), 330) if t < 2 else None]) for t in range(6)]
    return first + second


def test_a_cut_ends_every_track():
    pred = list(track_instances((g > 0 for g in cut_clip()), cuts=[6]))
    before = {int(k) for p in pred[:6] for k in np.unique(p[p > 0])}
    after = {int(k) for p in pred[6:] for k in np.unique(p[p > 0])}
    assert before == {1, 2} and after == {3, 4}


def test_after_a_cut_the_target_is_the_instrument_the_new_shot_shows_longest(two_tool_episode):
    folder, _ = two_tool_episode
    gt = cut_clip()
    for t, g in enumerate(gt):
        cv2.imwrite(str(folder / "masks" / f"{t:06d}.png"), (g > 0).astype(np.uint8))
    document = write_instances(folder, (135, 55), cuts=[6])
    assert [(s["start"], s["end"], s["chosen_by"]) for s in document["shots"]] == [(0, 6, "point"), (6, 12, "auto")]
    assert document["target"] == document["shots"][0]["target"] == 2
    masks = read_all(folder / "masks")
    assert all(iou(m == 1, g == 2) > 0.8 for m, g in zip(masks[:6], gt[:6]))
    assert all(iou(m == 1, g == 1) > 0.8 for m, g in zip(masks[6:], gt[6:]))
