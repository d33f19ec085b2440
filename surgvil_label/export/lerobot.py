"""LeRobot codebase v3.0 (what lerobot 0.4-0.6's `LeRobotDataset(repo_id, root=...)` reads).

    meta/info.json  meta/stats.json  meta/tasks.parquet  meta/episodes/chunk-000/file-000.parquet
    data/chunk-000/file-000.parquet  videos/observation.images.endoscope/chunk-000/file-000.mp4

All episodes share one data file and one H.264 video; an episode's frames sit at
`from_timestamp + frame_index / fps` in it. The action is the paper's relative action.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from surgvil_label.export.frames import (
    VIDEO, ImageStats, Progress, column_statistics, episode_columns, features, write_frames,
)
from surgvil_label.export.metadata import conventions, fps_value, frames_table, task_indices, write_parquet
from surgvil_label.export.sources import SourceEpisode
from surgvil_label.files import write_json
from surgvil_label.video import open_video_writer

DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def write_lerobot(root: Path, sources: list[SourceEpisode], speed: float, crf: int, tick: Progress) -> None:
    """Writes the v3.0 dataset of `sources` into the empty folder `root`; `tick()` once per frame encoded."""
    tasks = task_indices(sources)
    with_needle = any(s.needle is not None for s in sources)
    columns, first = [], 0
    for i, s in enumerate(sources):
        columns.append(episode_columns(s, i, first, tasks[s.task], absolute_action=False, with_needle=with_needle))
        first += s.frames
    fps, size = sources[0].labels.track.fps, (sources[0].camera["width"], sources[0].camera["height"])

    image_stats = ImageStats()
    video = root / VIDEO_PATH.format(video_key=VIDEO, chunk_index=0, file_index=0)
    with open_video_writer(video, *size, fps, crf=crf) as writer:
        for s in sources:
            write_frames(writer, s, image_stats, tick)

    data = {k: np.concatenate([c[k] for c in columns]) for k in columns[0]}
    write_parquet(frames_table(data), root / DATA_PATH.format(chunk_index=0, file_index=0))
    write_parquet(_episodes_table(sources, fps), root / "meta/episodes/chunk-000/file-000.parquet")
    write_parquet(_tasks_table(tasks), root / "meta/tasks.parquet")
    stats = {**column_statistics(columns), VIDEO: image_stats.to_json()}
    write_json(root / "meta/stats.json", stats)
    write_json(root / "meta/info.json", {
        "codebase_version": "v3.0",
        "robot_type": "dvrk",
        "total_episodes": len(sources),
        "total_frames": first,
        "total_tasks": len(tasks),
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 500,
        "fps": fps_value(fps),
        "splits": {"train": f"0:{len(sources)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features(columns[0], fps_value(fps), size),
        "surgvil_label": conventions(sources, speed, absolute_action=False),
    })


def _episodes_table(sources: list[SourceEpisode], fps: float):
    """meta/episodes: where each episode's rows and video frames are."""
    import pyarrow as pa

    lengths = np.array([s.frames for s in sources])
    ends = np.cumsum(lengths)
    starts = ends - lengths
    zeros = [0] * len(sources)
    video = f"videos/{VIDEO}"
    return pa.table({
        "episode_index": pa.array(range(len(sources)), pa.int64()),
        "tasks": pa.array([[s.task] for s in sources], pa.list_(pa.string())),
        "length": pa.array(lengths, pa.int64()),
        "data/chunk_index": pa.array(zeros, pa.int64()),
        "data/file_index": pa.array(zeros, pa.int64()),
        "dataset_from_index": pa.array(starts, pa.int64()),
        "dataset_to_index": pa.array(ends, pa.int64()),
        f"{video}/chunk_index": pa.array(zeros, pa.int64()),
        f"{video}/file_index": pa.array(zeros, pa.int64()),
        f"{video}/from_timestamp": pa.array(starts / fps, pa.float64()),
        f"{video}/to_timestamp": pa.array(ends / fps, pa.float64()),
        "meta/episodes/chunk_index": pa.array(zeros, pa.int64()),
        "meta/episodes/file_index": pa.array(zeros, pa.int64()),
    })


def _tasks_table(tasks: dict[str, int]):
    """meta/tasks.parquet as pandas writes a DataFrame indexed by the task string.

    lerobot reads it with `pd.read_parquet` and looks tasks up by index (`tasks.iloc[i].name`),
    so the pandas metadata must name `task` as the index column; pyarrow alone writes it
    here, so this process needs no pandas.
    """
    import pyarrow as pa

    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                            "metadata": {"encoding": "UTF-8"}}],
        "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
                     "metadata": None},
                    {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                     "metadata": None}],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    table = pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()),
                      "task": pa.array(list(tasks), pa.string())})
    return table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
