"""Runs in the stock lerobot's own venv (scripts/lerobot-env.sh): reads a dataset with
`LeRobotDataset(repo_id, root=...)` and saves what the loader returned, for the test to check.

    python read_with_lerobot.py DATASET_ROOT OUT.npz [--no-frames]

--no-frames reads (decodes) every frame but keeps none, for timing large datasets.
"""

import json
import sys
import time

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

root, out = sys.argv[1], sys.argv[2]
keep_frames = "--no-frames" not in sys.argv
VIDEO = "observation.images.endoscope"
dataset = LeRobotDataset("surgvil/test", root=root)  # offline: HF_HUB_OFFLINE=1 set by the caller
columns, frames, tasks, dtypes = {}, [], [], {}
start = time.perf_counter()
for i in range(len(dataset)):
    item = dataset[i]
    tasks.append(item.pop("task"))
    image = item.pop(VIDEO)
    dtypes = {k: str(v.dtype) for k, v in item.items()} | {VIDEO: str(image.dtype)}
    if keep_frames:  # as uint8: the loader's float32 frames would take 4x the memory
        frames.append((image.numpy() * 255).round().astype(np.uint8))
    for key, value in item.items():
        columns.setdefault(key, []).append(value.numpy())
seconds = time.perf_counter() - start
arrays = {key: np.stack(values) for key, values in columns.items()}
if keep_frames:
    arrays[VIDEO] = np.stack(frames)
summary = {
    "len": len(dataset), "fps": dataset.fps, "num_episodes": dataset.num_episodes,
    "num_frames": dataset.num_frames, "robot_type": dataset.meta.robot_type,
    "camera_keys": dataset.meta.camera_keys, "video_backend": dataset.video_backend, "tasks": tasks,
    "stats_keys": {k: sorted(v) for k, v in dataset.meta.stats.items()}, "dtypes": dtypes,
    "info": dataset.meta.info, "read_seconds": seconds, "items_per_second": len(dataset) / seconds,
}
np.savez(out, summary=json.dumps(summary, default=str), **arrays)
print(f"read {len(dataset)} items in {seconds:.2f} s ({len(dataset) / seconds:.1f} items/s)")
