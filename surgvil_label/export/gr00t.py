"""GR00T (Isaac-GR00T N1.5-N1.7, GR00T-H): the LeRobot v2.1 per-episode layout + meta/modality.json.

    meta/info.json  meta/episodes.jsonl  meta/tasks.jsonl  meta/episodes_stats.jsonl
    meta/modality.json  meta/stats.json
    data/chunk-000/episode_000000.parquet ...
    videos/chunk-000/observation.images.endoscope/episode_000000.mp4 ...

State and action are absolute poses as the Open-H dVRK embodiments store them
(`psm1_pose` = x, y, z, qx, qy, qz, qw at 0:7, `psm1_gripper` = jaw at 7:8; the trainer
makes actions relative itself). A single-arm dataset loads as GR00T's NEW_EMBODIMENT.
"""

from __future__ import annotations

import json
from pathlib import Path

from surgvil_label.actions import STATE_NAMES
from surgvil_label.export.frames import (
    ACTION, CONFIDENCE, NEEDLE, VIDEO, ImageStats, Progress, column_statistics, episode_columns, features,
    write_frames,
)
from surgvil_label.export.metadata import conventions, fps_value, frames_table, task_indices, write_parquet
from surgvil_label.export.sources import SourceEpisode
from surgvil_label.files import write_json
from surgvil_label.video import open_video_writer

CHUNK_SIZE = 1000
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
TASK = "annotation.human.task_description"  # a task_index column, as GR00T's annotations are
POSE_SLICES = {"psm1_pose": {"start": 0, "end": 7}, "psm1_gripper": {"start": 7, "end": 8}}


def modality(with_needle: bool) -> dict:
    """meta/modality.json: which slices of state/action are which, and where video and language are."""
    state = {key: {**s, "absolute": True, "dtype": "float32"} for key, s in POSE_SLICES.items()}
    extra = {"label_confidence": {"original_key": CONFIDENCE}}
    if with_needle:
        extra["needle_pose"] = {"original_key": NEEDLE}
    return {
        "state": state,
        "action": {key: dict(v) for key, v in state.items()},
        "video": {"endoscope": {"original_key": VIDEO}},
        "annotation": {"human.task_description": {"original_key": "task_index"}},
        "surgvil_label": extra,  # columns GR00T does not consume; ignored by its loader
    }


def write_gr00t(root: Path, sources: list[SourceEpisode], speed: float, crf: int, tick: Progress) -> None:
    """Writes the GR00T dataset of `sources` into the empty folder `root`; `tick()` once per frame encoded."""
    tasks = task_indices(sources)
    with_needle = any(s.needle is not None for s in sources)
    fps, size = sources[0].labels.track.fps, (sources[0].camera["width"], sources[0].camera["height"])
    columns, image_stats, first = [], ImageStats(), 0
    for i, s in enumerate(sources):
        c = episode_columns(s, i, first, tasks[s.task], absolute_action=True, with_needle=with_needle)
        c[TASK] = c["task_index"].copy()
        columns.append(c)
        first += s.frames
        paths = {"episode_chunk": i // CHUNK_SIZE, "episode_index": i}
        write_parquet(frames_table(c), root / DATA_PATH.format(**paths))
        episode_stats = ImageStats()
        with open_video_writer(root / VIDEO_PATH.format(**paths, video_key=VIDEO), *size, fps, crf=crf) as writer:
            write_frames(writer, s, episode_stats, tick)
        image_stats.counts += episode_stats.counts
        _append_jsonl(root / "meta/episodes_stats.jsonl", {
            "episode_index": i, "stats": {**column_statistics([c]), VIDEO: episode_stats.to_json()}})

    _write_jsonl(root / "meta/episodes.jsonl",
                 [{"episode_index": i, "tasks": [s.task], "length": s.frames} for i, s in enumerate(sources)])
    _write_jsonl(root / "meta/tasks.jsonl", [{"task_index": i, "task": t} for t, i in tasks.items()])
    write_json(root / "meta/modality.json", modality(with_needle))
    write_json(root / "meta/stats.json", {**column_statistics(columns), VIDEO: image_stats.to_json()})
    info_features = features(columns[0], fps_value(fps), size)
    info_features[ACTION]["names"] = list(STATE_NAMES)  # absolute actions: the next state
    write_json(root / "meta/info.json", {
        "codebase_version": "v2.1",
        "robot_type": "dvrk",
        "total_episodes": len(sources),
        "total_frames": first,
        "total_tasks": len(tasks),
        "total_videos": len(sources),
        "total_chunks": (len(sources) - 1) // CHUNK_SIZE + 1,
        "chunks_size": CHUNK_SIZE,
        "fps": fps_value(fps),
        "splits": {"train": f"0:{len(sources)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": info_features,
        "surgvil_label": conventions(sources, speed, absolute_action=True),
    })


def _write_jsonl(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _append_jsonl(path: Path, row: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f:
        f.write(json.dumps(row) + "\n")
