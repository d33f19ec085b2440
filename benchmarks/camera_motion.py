"""Precision and recall of camera-motion ("moved") and scene-cut detection on held-out
synthetic clips (seeds 900000+, never used by the tests), per motion kind and overall.

    python benchmarks/camera_motion.py [--clips 6] [--frames 48] [--size 320x180]

Each clip: one of none / pan / shake, 1-3 tools, and a cut at a random frame in every
other clip. Ground truth is gt.json "camera_motion"; estimates come from
surgvil_label.video.motion with the episode's masks and intrinsics (and, as a second
row, with neither).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from surgvil_label.synth import SynthConfig, synthesize_episode
from surgvil_label.video import Camera
from surgvil_label.video.motion import camera_motion

SEED = 900000
MOTIONS = ("none", "pan", "shake")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clips", type=int, default=6, help="clips per motion kind")
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--size", default="320x180")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    rows = {"masks+K": {m: [] for m in MOTIONS}, "no masks, no K": {m: [] for m in MOTIONS}}
    seconds = frames = 0
    with tempfile.TemporaryDirectory() as tmp:
        for j in range(args.clips):
            for motion in MOTIONS:
                seed = SEED + 10 * j + MOTIONS.index(motion)
                rng = np.random.default_rng(seed)
                cut = int(rng.integers(args.frames // 4, 3 * args.frames // 4)) if j % 2 else None
                config = SynthConfig(frames=args.frames, width=width, height=height, seed=seed, camera_motion=motion,
                                     tools=1 + j % 3, cut_at=cut)
                episode = Path(tmp) / f"{motion}-{j}"
                synthesize_episode(episode, config)
                gt = json.loads((episode / "gt.json").read_text())["camera_motion"]
                camera = Camera.load(episode / "camera.json")
                started = time.perf_counter()
                with_masks = camera_motion(episode / "video.mp4", 0, None, episode / "masks", camera=camera)
                seconds += time.perf_counter() - started
                frames += args.frames
                bare = camera_motion(episode / "video.mp4", 0, None, None)
                rows["masks+K"][motion] += list(zip(gt, with_masks))
                rows["no masks, no K"][motion] += list(zip(gt, bare))
    print(f"camera motion detection, {args.clips} clips x {len(MOTIONS)} kinds, {args.frames} frames, {width}x{height}; "
          f"{frames / seconds:.0f} frames/s estimating (masks+K)")
    print(f"{'inputs':16} {'motion':6} {'moved P':>8} {'moved R':>8} {'(pos)':>6} {'cut P':>6} {'cut R':>6} {'(pos)':>6}")
    for name, by_motion in rows.items():
        for motion in (*MOTIONS, "all"):
            pairs = sum(by_motion.values(), []) if motion == "all" else by_motion[motion]
            mp, mr, mn = _precision_recall(pairs, "moved")
            cp, cr, cn = _precision_recall(pairs, "cut")
            print(f"{name:16} {motion:6} {mp:8.3f} {mr:8.3f} {mn:6d} {cp:6.3f} {cr:6.3f} {cn:6d}")


def _precision_recall(pairs, key) -> tuple[float, float, int]:
    """Precision, recall and the number of truly positive frames; 1.0 where undefined."""
    tp = sum(g[key] and e[key] for g, e in pairs)
    fp = sum(e[key] and not g[key] for g, e in pairs)
    fn = sum(g[key] and not e[key] for g, e in pairs)
    return (tp / (tp + fp) if tp + fp else 1.0), (tp / (tp + fn) if tp + fn else 1.0), tp + fn


if __name__ == "__main__":
    main()
