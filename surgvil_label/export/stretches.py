"""Still stretches of an episode: the parts between camera motion and cuts (`--camera-motion split`).

Actions are relative motions in the camera frame, so the transition from episode frame
i-1 to frame i is corrupted when frame i moved (the endoscope turned in between) or
starts a new shot (a cut); every other transition is sound. A stretch is a range of
episode frames [start, end) with no corrupted transition inside it.
"""

from __future__ import annotations

from collections.abc import Iterable


def corrupted_frames(motion: dict, frames: int) -> list[int]:
    """Sorted episode frames i whose transition from i-1 is corrupted, from a camera_motion.json document.

    `moved_frames` and `cuts` count from the episode's first frame; frame 0 has no
    transition before it, so it is never one. A frame past the episode's `frames` is a
    ValueError (the file belongs to another labelling of the episode).
    """
    flagged = {int(i) for i in (*motion.get("moved_frames", ()), *motion.get("cuts", ()))}
    outside = sorted(i for i in flagged if not 0 <= i < frames)
    if outside:
        raise ValueError(f"camera_motion.json flags frame {outside[0]} but the episode has {frames} frames")
    return sorted(flagged - {0})


def still_pieces(frames: int, corrupted: Iterable[int]) -> list[tuple[int, int]]:
    """The episode's frames [0, frames) cut before every corrupted frame: ordered [start, end) ranges covering it."""
    edges = sorted({i for i in corrupted if 0 < i < frames})
    starts, ends = [0, *edges], [*edges, frames]
    return list(zip(starts, ends))


def still_stretches(frames: int, corrupted: Iterable[int], min_frames: int = 1) -> list[tuple[int, int]]:
    """The pieces of `still_pieces` at least `min_frames` long, in order; the shorter ones are dropped."""
    return [(a, b) for a, b in still_pieces(frames, corrupted) if b - a >= min_frames]
