"""The still stretches `--camera-motion split` exports: pure functions, checked as properties."""

import pytest
from hypothesis import given, strategies as st

from surgvil_label.export.stretches import corrupted_frames, still_pieces, still_stretches


@st.composite
def episodes(draw):
    """(frames, corrupted frames, min_frames): any episode length, any flags inside it."""
    frames = draw(st.integers(1, 200))
    corrupted = draw(st.lists(st.integers(0, frames - 1), max_size=frames))
    return frames, corrupted, draw(st.integers(1, 30))


@given(episodes())
def test_stretches_are_ordered_disjoint_inside_and_never_span_a_corrupted_transition(episode):
    frames, corrupted, min_frames = episode
    stretches = still_stretches(frames, corrupted, min_frames)
    for a, b in stretches:
        assert 0 <= a < b <= frames and b - a >= min_frames
        assert not any(a < i < b for i in corrupted)  # i-1 and i both inside: the transition i-1 -> i
    assert all(b0 <= a1 for (_, b0), (a1, _) in zip(stretches, stretches[1:]))


@given(episodes())
def test_stretches_and_the_dropped_frames_cover_the_episode(episode):
    frames, corrupted, min_frames = episode
    pieces = still_pieces(frames, corrupted)
    assert pieces[0][0] == 0 and pieces[-1][1] == frames
    assert all(b0 == a1 for (_, b0), (a1, _) in zip(pieces, pieces[1:]))  # pieces tile [0, frames)
    kept = {i for a, b in still_stretches(frames, corrupted, min_frames) for i in range(a, b)}
    dropped = {i for a, b in pieces if b - a < min_frames for i in range(a, b)}
    assert not kept & dropped and kept | dropped == set(range(frames))
    # Every piece ends just before a corrupted frame (or at the episode's end): nothing is cut needlessly.
    assert {b for _, b in pieces[:-1]} == set(corrupted) - {0}


def test_a_turn_and_a_cut_split_the_episode_and_short_pieces_are_dropped():
    # frames 12-14 moved (the turn spans 11 -> 14), a cut at 30
    assert still_pieces(40, [12, 13, 14, 30]) == [(0, 12), (12, 13), (13, 14), (14, 30), (30, 40)]
    assert still_stretches(40, [12, 13, 14, 30], min_frames=10) == [(0, 12), (14, 30), (30, 40)]
    assert still_stretches(40, [], min_frames=10) == [(0, 40)]


def test_corrupted_frames_come_from_moved_frames_and_cuts_and_frame_zero_has_no_transition():
    assert corrupted_frames({"moved_frames": [5, 3], "cuts": [3, 8, 0]}, 10) == [3, 5, 8]
    assert corrupted_frames({"moved_frames": [], "cuts": []}, 10) == []
    with pytest.raises(ValueError, match="flags frame 12 but the episode has 10 frames"):
        corrupted_frames({"moved_frames": [12], "cuts": []}, 10)
