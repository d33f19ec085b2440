"""What both dataset layouts write per frame: the columns, the video, their statistics."""

from __future__ import annotations

from collections.abc import Callable
import numpy as np

from surgvil_label.actions import ACTION_NAMES, STATE_NAMES, statistics
from surgvil_label.export.sources import NEEDLE_NAMES, SourceEpisode
from surgvil_label.video import read_frames

STATE, ACTION = "observation.state", "action"
CONFIDENCE, NEEDLE = "observation.meta.label_confidence", "observation.needle_pose"
VIDEO = "observation.images.endoscope"
Progress = Callable[[int, int], None]  # (frames done, frames in all)


def episode_columns(source: SourceEpisode, episode_index: int, first_index: int, task_index: int, *,
                    absolute_action: bool, with_needle: bool) -> dict[str, np.ndarray]:
    """The data columns of one episode: {name: (N,) or (N, D) array}.

    `absolute_action` (GR00T, Open-H): the action is the next frame's state (the last frame
    holds its own); otherwise the relative action of `surgvil_label.actions`.
    """
    labels = source.labels
    n = labels.frames
    state = labels.state
    action = np.concatenate([state[1:], state[-1:]]) if absolute_action else labels.action
    columns = {
        STATE: state.astype(np.float32),
        ACTION: action.astype(np.float32),
        CONFIDENCE: labels.track.confidence.astype(np.float32),
        "timestamp": (np.arange(n) / labels.track.fps).astype(np.float32),
        "frame_index": np.arange(n, dtype=np.int64),
        "episode_index": np.full(n, episode_index, dtype=np.int64),
        "index": np.arange(first_index, first_index + n, dtype=np.int64),
        "task_index": np.full(n, task_index, dtype=np.int64),
    }
    if with_needle:  # the same first-frame value on every frame; zeros with seen = 0 where no needle
        needle = source.needle if source.needle is not None else np.zeros(len(NEEDLE_NAMES))
        columns[NEEDLE] = np.tile(needle.astype(np.float32), (n, 1))
    return columns


def features(columns: dict[str, np.ndarray], fps: float, size: tuple[int, int]) -> dict:
    """LeRobot `info.json` features for these columns and the endoscope video (size = (width, height))."""
    names = {STATE: list(STATE_NAMES), ACTION: list(ACTION_NAMES), NEEDLE: list(NEEDLE_NAMES)}
    out = {
        VIDEO: {
            "dtype": "video", "shape": [size[1], size[0], 3], "names": ["height", "width", "channels"],
            "info": {"video.height": size[1], "video.width": size[0], "video.codec": "h264",
                     "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                     "video.channels": 3, "has_audio": False},
        },
    }
    for key, values in columns.items():
        shape = [1] if values.ndim == 1 else [values.shape[1]]
        out[key] = {"dtype": str(values.dtype), "shape": shape, "names": names.get(key)}
    return out


def column_statistics(columns: list[dict[str, np.ndarray]]) -> dict[str, dict[str, list]]:
    """`statistics` of every column over all episodes (mean/std after 2/98 % clipping, min, max, q01, q99)."""
    return {key: statistics(np.concatenate([c[key] for c in columns])) for key in columns[0]}


class ImageStats:
    """Per-channel statistics of video frames in [0, 1], from 256-bin histograms.

    Policies such as ACT normalise images with mean and std from `stats.json`; LeRobot
    keeps them as (3, 1, 1) arrays. Frames are subsampled 4x per axis: the statistics
    of a smooth image barely change, and it keeps the export fast.
    """

    def __init__(self):
        self.counts = np.zeros((3, 256), dtype=np.int64)

    def add(self, rgb: np.ndarray) -> None:
        pixels = rgb[::4, ::4].reshape(-1, 3)
        for c in range(3):
            self.counts[c] += np.bincount(pixels[:, c], minlength=256)

    def to_json(self) -> dict[str, list]:
        levels = np.arange(256) / 255.0
        stats = {k: [] for k in ("mean", "std", "min", "max", "q01", "q99")}
        for counts in self.counts:
            total = counts.sum()
            mean = (counts * levels).sum() / total
            cdf = np.cumsum(counts) / total
            seen = np.nonzero(counts)[0]
            values = {"mean": mean, "std": np.sqrt((counts * (levels - mean) ** 2).sum() / total),
                      "min": levels[seen[0]], "max": levels[seen[-1]],
                      "q01": levels[np.searchsorted(cdf, 0.01)], "q99": levels[np.searchsorted(cdf, 0.99)]}
            for k, v in values.items():
                stats[k].append([[float(v)]])
        return {**stats, "count": [int(self.counts[0].sum())]}


def write_frames(writer, source: SourceEpisode, image_stats: ImageStats, progress: Callable[[], None]) -> None:
    """Encodes the episode's output frames: each shows its nearest source frame (`source_index`)."""
    picks = source.labels.track.source_index  # non-decreasing episode frame numbers
    k, i = 0, -1
    for i, rgb in enumerate(read_frames(source.video, source.start, source.end)):
        while k < len(picks) and picks[k] == i:
            writer.write(rgb)
            image_stats.add(rgb)
            progress()
            k += 1
        if k == len(picks):
            break
    if k != len(picks):
        raise ValueError(f"{source.video}: ended after {source.start + i + 1} frames, before frame "
                         f"{source.start + picks[k]} of episode {source.folder}; the video has changed, label it again")
