"""The closed-form shaft axis (pose/shaft.py) from ground-truth and from segmented masks.

    python benchmarks/shaft_axis.py [--episodes 2] [--frames 60] [--first-seed 700000] [--checkpoint CKPT]

Per mask source: the axis direction's angle to the true shaft axis and the origin's
distance to the true shaft origin (median, p90), its depth error (median, signed: negative
is nearer), and the share of frames whose direction is more than 5 deg off. Episodes are
those of `pose_accuracy.py` (held-out seeds 700000+, both instruments, 960x540); seeds
600000+ are the development ones.
"""

import argparse
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np

from surgvil_label.labels import TOOL_VALUES
from surgvil_label.pose.episode import load_camera
from surgvil_label.pose.shaft import shaft_axis_from_mask
from surgvil_label.segment.infer import segment_video
from surgvil_label.synth import SynthConfig, synthesize_episode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=2, help="per instrument")
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--first-seed", type=int, default=700000)
    parser.add_argument("--checkpoint", type=Path, default=None, help="segmenter (default: the shipped one)")
    args = parser.parse_args()
    errors = {"masks": [], "predicted": []}
    with tempfile.TemporaryDirectory() as tmp:
        for instrument in ("lnd", "mcs"):
            for k in range(args.episodes):
                seed = args.first_seed + 100 * (instrument == "mcs") + k
                episode = synthesize_episode(Path(tmp) / f"{instrument}-{seed}",
                                             SynthConfig(instrument=instrument, frames=args.frames, seed=seed)).path
                segment_video(episode / "video.mp4", episode / "predicted", checkpoint=args.checkpoint)
                for source, rows in errors.items():
                    rows += axis_errors(episode, source)
    print(f"shaft axis, {2 * args.episodes} episodes x {args.frames} frames from seed {args.first_seed}, 960x540")
    print(f"{'masks':10s} {'direction (deg)':>18s} {'origin (mm)':>14s} {'depth (mm)':>11s} {'> 5 deg':>8s}")
    for source, rows in errors.items():
        direction, origin, depth = np.array(rows).T
        print(f"{'true' if source == 'masks' else source:10s} {np.median(direction):8.2f} {np.percentile(direction, 90):9.2f}"
              f" {np.nanmedian(origin):6.2f} {np.nanpercentile(origin, 90):7.2f} {np.nanmedian(depth):+11.2f} {np.mean(direction > 5):8.1%}")


def axis_errors(episode: Path, masks: str) -> list[tuple[float, float, float]]:
    """(direction deg, origin mm, depth mm) for each frame with an axis; a frame without one counts as 90 deg."""
    gt = json.loads((episode / "gt.json").read_text())
    K = load_camera(episode / "camera.json").K
    rows = []
    for frame in gt["frames"]:
        labels = cv2.imread(str(episode / masks / f"{frame['index']:06d}.png"), cv2.IMREAD_GRAYSCALE)
        axis = shaft_axis_from_mask(np.isin(labels, TOOL_VALUES), K)
        T = np.array(frame["T_camera_shaft"])
        if axis is None:
            rows.append((90.0, np.nan, np.nan))
            continue
        angle = np.degrees(np.arccos(np.clip(axis.direction @ T[:3, 2], -1.0, 1.0)))
        d = (axis.origin - T[:3, 3]) * 1000
        rows.append((angle, float(np.linalg.norm(d)), float(d[2])))
    return rows


if __name__ == "__main__":
    main()
