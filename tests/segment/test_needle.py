import json
import math

import cv2
import numpy as np
import pytest

from surgvil_label.segment.needle import NeedlePose, needle_errors, needle_pose, write_needle_json

SEEDS = range(800000, 800010)


def first_mask(episode):
    return cv2.imread(str(episode / "masks" / "000000.png"), cv2.IMREAD_UNCHANGED)


def drawn_needle(*, centre=(200.0, 150.0), radius=60.0, heading_deg=-90.0, arc_deg=135.0, wire=5, thread=2,
                 shape=(300, 400)):
    """A label mask with a drawn 3/8-circle needle and its thread, the truth, and the arc (200, 2).

    The arc runs from the tip (angle heading - arc/2) to the swaged end (heading + arc/2);
    the thread leaves the swaged end straight along the arc's end tangent.
    """
    h = math.radians(heading_deg)
    c = np.array(centre) - radius * np.array([math.cos(h), math.sin(h)])
    angles = h + np.radians(np.linspace(-arc_deg / 2, arc_deg / 2, 200))
    arc = c + radius * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    end_tangent = np.array([-math.sin(angles[-1]), math.cos(angles[-1])])
    mask = np.zeros(shape, np.uint8)
    if thread:
        cv2.line(mask, _px(arc[-1]), _px(arc[-1] + 120 * end_tangent), 2, thread)
    cv2.polylines(mask, [np.round(arc).astype(np.int32)], False, 2, wire)
    truth = {"center_px": list(centre), "tangent_px": [-math.sin(h), math.cos(h)]}
    return mask, truth, arc


def _px(point):
    return tuple(int(v) for v in np.round(point))


def test_synthetic_needles_are_found_to_a_few_pixels(synth_episode):
    errors = []
    for seed in SEEDS:
        episode = synth_episode(needle=True, seed=seed, frames=1, width=960, height=540)
        truth = json.loads((episode / "gt.json").read_text())["needle"]
        errors.append(needle_errors(needle_pose(first_mask(episode)), truth))
    centre, tangent = np.array(errors).T
    found = np.isfinite(centre)
    assert found.sum() >= len(SEEDS) - 1  # a needle whose two ends are both under the tool is refused
    assert np.median(centre) <= 3.0 and np.median(tangent) <= 10.0
    assert ((centre <= 3.0) & (tangent <= 10.0)).sum() >= 0.7 * len(SEEDS)
    assert centre[found].max() <= 15.0 and tangent[found].max() <= 20.0


def test_an_episode_without_a_needle_gives_null_with_a_reason(synth_episode, tmp_path):
    pose = write_needle_json(synth_episode(needle=False, seed=3, frames=1) / "masks" / "000000.png",
                             tmp_path / "needle.json")
    assert pose.centre is None and pose.reason == "no needle pixels in the first frame"
    assert json.loads((tmp_path / "needle.json").read_text()) == {"frame": 0, "needle": None,
                                                                  "reason": "no needle pixels in the first frame"}


def test_an_empty_mask_gives_null_with_a_reason():
    document = needle_pose(np.zeros((96, 160), np.uint8)).to_json()
    assert document["needle"] is None and document["reason"] == "no needle pixels in the first frame"


def test_a_drawn_needle_gives_its_midpoint_and_the_tangent_towards_the_thread():
    mask, truth, _ = drawn_needle(heading_deg=-60.0)
    pose = needle_pose(mask)
    centre_error, tangent_error = needle_errors(pose, truth)
    assert pose.oriented and pose.ends_seen == 2
    assert centre_error <= 1.0 and tangent_error <= 2.0
    assert pose.radius_px == pytest.approx(60.0, abs=1.0)


def test_a_thread_crossing_the_needle_is_not_taken_for_it():
    mask, truth, arc = drawn_needle(heading_deg=30.0)
    cv2.line(mask, _px(arc[70] + (-80, 90)), _px(arc[70] + (80, -90)), 2, 2)  # another loop of thread
    centre_error, tangent_error = needle_errors(needle_pose(mask), truth)
    assert centre_error <= 1.5 and tangent_error <= 3.0


@pytest.mark.parametrize("hidden_end", [0, -1], ids=["tip", "swaged end and thread"])
def test_one_end_under_the_tool_is_measured_from_the_other(hidden_end):
    mask, truth, arc = drawn_needle(heading_deg=120.0, thread=2 if hidden_end == 0 else 0)
    cv2.circle(mask, _px(arc[12 if hidden_end == 0 else -13]), 16, 1, -1)
    pose = needle_pose(mask)
    centre_error, tangent_error = needle_errors(pose, truth)
    assert pose.ends_seen == 1 and pose.oriented
    assert centre_error <= 3.0 and tangent_error <= 5.0


def test_a_needle_cut_by_the_image_border_is_measured_from_the_end_in_view():
    mask, truth, arc = drawn_needle(heading_deg=0.0)  # the tip is the arc's topmost point
    top = int(arc[12][1])
    pose = needle_pose(np.ascontiguousarray(mask[top:]))
    moved = {**truth, "center_px": [truth["center_px"][0], truth["center_px"][1] - top]}
    centre_error, tangent_error = needle_errors(pose, moved)
    assert pose.ends_seen == 1 and pose.oriented
    assert centre_error <= 3.0 and tangent_error <= 5.0


def test_both_ends_under_the_tool_give_null_with_a_reason():
    mask, _, arc = drawn_needle()
    for k in (12, -13):
        cv2.circle(mask, _px(arc[k]), 16, 1, -1)
    pose = needle_pose(mask)
    assert pose.centre is None and pose.reason == "needle hidden by the tool: neither end is seen"


def test_without_a_thread_the_tangent_is_unoriented_and_scored_modulo_sign():
    mask, truth, _ = drawn_needle(heading_deg=10.0, thread=0)
    pose = needle_pose(mask)
    assert not pose.oriented and pose.to_json()["needle"]["tangent_oriented"] is False
    flipped = {**truth, "tangent_px": [-v for v in truth["tangent_px"]]}
    assert needle_errors(pose, truth)[1] <= 2.0 and needle_errors(pose, flipped)[1] <= 2.0


def test_a_wire_as_thin_as_the_thread_is_refused():
    mask, _, _ = drawn_needle(wire=1, thread=1)
    pose = needle_pose(mask)
    assert pose.centre is None and pose.reason.startswith("no needle wire")


def test_needle_json_has_the_ground_truth_keys(tmp_path):
    mask, truth, _ = drawn_needle()
    pose = write_needle_json(mask, tmp_path / "needle.json")
    document = json.loads((tmp_path / "needle.json").read_text())
    assert document["frame"] == 0 and document["reason"] is None
    assert set(truth) <= set(document["needle"])
    assert document["needle"]["center_px"] == pytest.approx(list(pose.centre), abs=1e-3)
    assert math.hypot(*document["needle"]["tangent_px"]) == pytest.approx(1.0, abs=1e-5)
    assert list(tmp_path.iterdir()) == [tmp_path / "needle.json"]


def test_a_miss_scores_infinite_and_a_missing_ground_truth_is_refused():
    assert needle_errors(NeedlePose(reason="needle region too small"), {"center_px": [0, 0], "tangent_px": [1, 0]}) == (
        math.inf, math.inf)
    with pytest.raises(ValueError, match="no needle"):
        needle_errors(NeedlePose(centre=(0.0, 0.0), tangent=(1.0, 0.0)), None)


@pytest.mark.parametrize("bad", [np.zeros((4, 4, 2), np.uint8), np.zeros((4, 4), np.int64)], ids=["shape", "dtype"])
def test_masks_that_are_not_uint8_labels_are_refused(bad):
    with pytest.raises(ValueError, match="mask must be"):
        needle_pose(bad)
