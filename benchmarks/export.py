"""Dataset export throughput and size, and the stock lerobot loader's read speed.

    python benchmarks/export.py [--episodes 4] [--frames 300] [--size 960x540] [--no-loader]

The dataset is built from synthetic episodes whose ground-truth poses are written as
poses.json (confidence 1): fitting is skipped, since it is not what is measured here.
At the default speed factor 1.2, 4 episodes of 300 source frames give 1,000 output
frames. Throughput counts output frames per second of `export_dataset` (decode the
source video, pick frames, encode H.264, write parquet, statistics, checksums). The
loader's read speed is `LeRobotDataset[i]` items per second over the whole dataset,
video decoding included, in the venv of scripts/lerobot-env.sh (built on first use).
"""

import argparse
import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

from surgvil_label import pipeline
from surgvil_label.export import export_dataset
from surgvil_label.synth import SynthConfig, synthesize_episode
from surgvil_label.video import Camera

ROOT = Path(__file__).resolve().parents[1]


def gt_episode(tmp: Path, index: int, frames: int, size: tuple[int, int]) -> Path:
    """A labelled episode folder whose poses.json is a synthetic clip's ground truth."""
    config = SynthConfig(frames=frames, width=size[0], height=size[1], needle=index % 2 == 0, seed=100 + index)
    clip = synthesize_episode(tmp / f"clip{index}", config).path
    out = tmp / f"episode{index}"
    pipeline.create_episode(out, clip / "video.mp4", "lnd", "pick up the needle", Camera.load(clip / "camera.json"))
    gt = json.loads((clip / "gt.json").read_text())
    for f in gt["frames"]:
        f.update(confidence=1.0, flags=[])
    (out / "poses.json").write_text(json.dumps(gt))
    needle = {k: gt["needle"][k] for k in ("center_px", "tangent_px")} if gt["needle"] else None
    (out / "needle.json").write_text(json.dumps({"frame": 0, "needle": needle, "reason": None}))
    return out


def read_speed(dataset: Path, tmp: Path) -> str:
    setup = subprocess.run(["bash", str(ROOT / "scripts/lerobot-env.sh")], capture_output=True, text=True)
    if setup.returncode != 0:
        return f"not measured: scripts/lerobot-env.sh failed ({setup.stderr.strip().splitlines()[-1]})"
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(tmp / "hf")}
    reader = ROOT / "tests/export/read_with_lerobot.py"
    command = [setup.stdout.split()[-1], str(reader), str(dataset), str(tmp / "read.npz"), "--no-frames"]
    result = subprocess.run(command, capture_output=True, text=True, env=env)
    return result.stdout.strip() if result.returncode == 0 else f"failed: {result.stderr.strip()[-500:]}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--frames", type=int, default=300, help="source frames per episode")
    parser.add_argument("--size", default="960x540")
    parser.add_argument("--no-loader", action="store_true", help="skip the lerobot read speed")
    args = parser.parse_args()
    size = tuple(int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        start = time.perf_counter()
        episodes = [gt_episode(tmp, i, args.frames, size) for i in range(args.episodes)]
        print(f"{args.episodes} synthetic episodes of {args.frames} frames at {size[0]}x{size[1]} "
              f"({time.perf_counter() - start:.0f} s to make)")
        for fmt in ("lerobot", "gr00t"):
            start = time.perf_counter()
            manifest = export_dataset(episodes, tmp / fmt, fmt)
            seconds = time.perf_counter() - start
            frames = manifest["total_frames"]
            size_bytes = sum(f["bytes"] for f in manifest["files"].values())
            video = sum(f["bytes"] for name, f in manifest["files"].items() if name.endswith(".mp4"))
            print(f"  export {fmt:8s} {frames} frames in {seconds:5.1f} s = {frames / seconds:6.1f} frames/s; "
                  f"{size_bytes / frames / 1024:5.1f} KiB/frame ({video / size_bytes:.0%} video)")
        if not args.no_loader:
            print(f"  lerobot 0.4.4 LeRobotDataset read: {read_speed(tmp / 'lerobot', tmp)}")


if __name__ == "__main__":
    main()
