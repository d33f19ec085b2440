"""The labelled episodes an export reads, checked before anything is written.

An episode folder (DESIGN.md "Stage contracts") gives the task and frame range
(`episode.json`), the intrinsics (`camera.json`), the fitted poses (`poses.json`),
where a needle was seen its first-frame centre and tangent (`needle.json`), and where the
camera stage ran the frames the endoscope moved or a shot began (`camera_motion.json`;
an episode without one, labelled before that stage existed, counts as still).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from surgvil_label.actions import EpisodeActions, PoseTrack, episode_actions, load_track
from surgvil_label.export.stretches import corrupted_frames

NEEDLE_NAMES = ("center_x_px", "center_y_px", "tangent_x", "tangent_y", "seen")


@dataclass(frozen=True)
class SourceEpisode:
    """One episode folder (or a part of it), its labels computed for the export's speed factor."""

    folder: Path
    task: str
    instrument: str
    video: Path
    start: int  # the video's frame range [start, end) this episode covers
    end: int
    camera: dict
    labels: EpisodeActions
    needle: np.ndarray | None  # (5,) NEEDLE_NAMES, first frame, pixels of the undistorted image
    poses: PoseTrack  # one pose per video frame of [start, end), before resampling
    corrupted: tuple[int, ...] = ()  # frames i (from `start`) whose transition from i-1 spans camera motion or a cut
    part: int = 0  # which still stretch of the folder's episode this is, of `parts`
    parts: int = 1

    @property
    def frames(self) -> int:
        return self.labels.frames


def load_source(folder: str | Path, speed: float) -> SourceEpisode:
    """The episode in `folder`, or a ValueError naming the folder and what to run."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such episode folder")
    episode = _json(folder / "episode.json", "create the episode with `surgvil-label label`")
    camera = _json(folder / "camera.json", "create the episode with `surgvil-label label`")
    if not (folder / "poses.json").exists():
        raise ValueError(f"{folder}: no poses.json; run `surgvil-label label` on this episode first")
    track = load_track(folder)
    frames = episode["end"] - episode["start"]
    if len(track) != frames:
        raise ValueError(f"{folder}: poses.json has {len(track)} frames but the episode has {frames}; "
                         "label it again (`surgvil-label label --overwrite`)")
    video = Path(episode["video"])
    if not video.exists():
        raise ValueError(f"{folder}: its video {video} is missing; put it back or label the episode again")
    return SourceEpisode(folder, episode["task"], episode["instrument"], video, episode["start"], episode["end"],
                         camera, episode_actions(track, speed), _needle(folder / "needle.json"), track,
                         _corrupted(folder, episode))


def source_part(source: SourceEpisode, start: int, end: int, speed: float, part: int, parts: int) -> SourceEpisode:
    """Frames [start, end) of `source` (counted from its first frame) as an episode of their own.

    The poses are cut first and then resampled, so no output frame is interpolated across
    the cut. The needle was located on the episode's first frame: a part that starts
    later, after the camera moved, has none.
    """
    p = source.poses
    poses = PoseTrack(p.fps, p.position[start:end], p.quat_wxyz[start:end], p.jaw[start:end],
                      p.confidence[start:end], p.source_index[start:end] - start)
    return replace(source, start=source.start + start, end=source.start + end, labels=episode_actions(poses, speed),
                   needle=source.needle if start == 0 else None, poses=poses, corrupted=(), part=part, parts=parts)


def load_sources(folders: list[str | Path], speed: float) -> list[SourceEpisode]:
    """Every episode, checked to share one fps and frame size (one dataset has one of each)."""
    if not folders:
        raise ValueError("no episodes given; name at least one episode folder")
    seen = set()
    for f in folders:
        if Path(f).resolve() in seen:
            raise ValueError(f"{f}: given twice; name each episode once")
        seen.add(Path(f).resolve())
    sources = [load_source(f, speed) for f in folders]
    first = sources[0]
    for s in sources[1:]:
        if s.labels.track.fps != first.labels.track.fps:
            raise ValueError(f"{s.folder}: {s.labels.track.fps} fps but {first.folder} has "
                             f"{first.labels.track.fps}; export episodes of one frame rate together")
        if _size(s) != _size(first):
            raise ValueError(f"{s.folder}: frames are {_size(s)[0]}x{_size(s)[1]} but {first.folder}'s are "
                             f"{_size(first)[0]}x{_size(first)[1]}; export episodes of one frame size together")
    return sources


def _size(source: SourceEpisode) -> tuple[int, int]:
    return source.camera["width"], source.camera["height"]


def _json(path: Path, fix: str) -> dict:
    if not path.exists():
        raise ValueError(f"{path.parent}: no {path.name}; {fix}")
    try:
        return json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path}: unreadable ({e}); {fix}") from None


def _corrupted(folder: Path, episode: dict) -> tuple[int, ...]:
    """camera_motion.json's moved frames and cuts (frame 0 aside); none without the file."""
    path, fix = folder / "camera_motion.json", "label the episode again (`surgvil-label label --overwrite`)"
    if not path.exists():
        return ()
    motion = _json(path, fix)
    if "start" in motion and (motion["start"], motion.get("end")) != (episode["start"], episode["end"]):
        raise ValueError(f"{path}: covers video frames {motion['start']}-{motion.get('end')} but the episode is "
                         f"{episode['start']}-{episode['end']}; {fix}")
    try:
        return tuple(corrupted_frames(motion, episode["end"] - episode["start"]))
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path}: {e}; {fix}") from None


def _needle(path: Path) -> np.ndarray | None:
    """needle.json as [cx, cy, tx, ty, 1], or None where no needle was seen (or no file)."""
    if not path.exists():
        return None
    needle = json.loads(path.read_text()).get("needle")
    if needle is None:
        return None
    return np.array([*needle["center_px"], *needle["tangent_px"], 1.0], dtype=np.float64)
