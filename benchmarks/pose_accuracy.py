"""Pose accuracy and speed of the fit on held-out synthetic episodes, ground-truth masks as input.

    python benchmarks/pose_accuracy.py [--episodes 2] [--frames 60] [--device cpu]

Seeds 700000-700999 are held out: no development or calibration run uses them
(calibration uses 900000-900999).
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from surgvil_label.pose.accuracy import pose_errors
from surgvil_label.pose.config import FitConfig
from surgvil_label.pose.episode import fit_video, load_camera
from surgvil_label.synth import SynthConfig, synthesize_episode

HELD_OUT_SEED = 700000


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="per instrument")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    errors, seconds, frames = {}, 0.0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for instrument in ("lnd", "mcs"):
            for k in range(args.episodes):
                seed = HELD_OUT_SEED + 100 * (instrument == "mcs") + k
                episode = Path(tmp) / f"{instrument}-{seed}"
                synthesize_episode(episode, SynthConfig(instrument=instrument, frames=args.frames, seed=seed))
                started = time.perf_counter()
                poses = fit_video(episode / "video.mp4", instrument, load_camera(episode / "camera.json"),
                                  episode / "masks", config=FitConfig(device=args.device))
                seconds += time.perf_counter() - started
                frames += len(poses["frames"])
                for key, values in pose_errors(poses, json.loads((episode / "gt.json").read_text())).items():
                    errors.setdefault(key, []).append(values)
                print(f"  {instrument} seed {seed}: {len(poses['frames'])} frames fitted", flush=True)
    print(f"\n{frames} frames, 960x540, device {args.device}: {frames / seconds:.2f} frames/s "
          f"({seconds / frames:.3f} s per frame, reading and fitting)")
    print(f"{'error':14s} {'median':>9s} {'p90':>9s}")
    for key, values in errors.items():
        v = np.concatenate(values)
        unit, scale = ("mm", 1000.0) if key.endswith("_m") else ("deg", 1.0)
        name = f"{key.rsplit('_', 1)[0]} ({unit})"
        print(f"{name:14s} {np.median(v) * scale:9.2f} {np.percentile(v, 90) * scale:9.2f}")


if __name__ == "__main__":
    main()
